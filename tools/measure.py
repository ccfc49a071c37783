"""Measurement helpers shared by the benchmarks in tools/ (run as scripts, so this folder is on sys.path)."""

from __future__ import annotations

import gc
import time
import tracemalloc


def time_call(fn, *args) -> float:
    """Wall seconds of one call, after a garbage collection so earlier garbage is not charged to it."""
    gc.collect()
    t = time.perf_counter()
    fn(*args)
    return time.perf_counter() - t


def traced_peak(fn, *args) -> int:
    """tracemalloc peak (bytes of Python and numpy allocations) of one call."""
    gc.collect()
    tracemalloc.start()
    fn(*args)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    return peak
