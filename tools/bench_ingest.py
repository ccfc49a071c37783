#!/usr/bin/env python3
"""Ingestion benchmark: px4mix.logs.read_ulog (FlightLog construction incl. segmentation) vs pyulog's own parse.

For every ULog given (default: ../shared/logs/px4/*.ulg) it times, interleaved in each round so machine load
hits all three alike:
  bare      pyulog.ULog(path)                        (everything parsed, pyulog's default)
  filtered  pyulog.ULog(path, px4_topics.TOPICS)     (the same topics the reader maps)
  flightlog px4mix.logs.ulog.reader.read_ulog(path)         (scan + filtered parse + mapping + segmentation)
and reports the median of ``--rounds`` runs, the ratios flightlog/bare and flightlog/filtered, and peak
memory above the interpreter baseline as a multiple of the file size, two ways: the tracemalloc peak of one
call (Python and numpy allocations) and the resident-set growth of one call in a fresh interpreter (which
also counts the memory-mapped file pages the framing scan touches).

    python tools/bench_ingest.py [--rounds 7] [LOG.ulg ...]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import platform
import statistics
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from measure import time_call, traced_peak  # noqa: E402

from pyulog import ULog  # noqa: E402

from px4mix.logs.px4.topics import TOPICS  # noqa: E402
from px4mix.logs.ulog.reader import read_ulog  # noqa: E402

TARGET_TIME_RATIO = 1.5  # FlightLog construction vs pyulog's own parse (issue 2)
TARGET_MEMORY_RATIO = 3.0  # peak memory above baseline vs file size (issue 2)


def _quiet(fn):
    def run(path):
        with contextlib.redirect_stdout(io.StringIO()):
            return fn(path)

    return run


METHODS = {
    "bare": _quiet(lambda p: ULog(str(p))),
    "filtered": _quiet(lambda p: ULog(str(p), list(TOPICS))),
    "flightlog": lambda p: read_ulog(p),
}


_RSS_CHILD = """
import sys
sys.path.insert(0, {repo!r})
import numpy, pandas, pyulog.core
from px4mix.logs.ulog.reader import read_ulog
import px4mix.logs.segmentation, px4mix.logs.px4.outputs  # lazily imported by the reader: not per-file memory
x = numpy.random.default_rng(0).normal(size=(64, 4))  # first BLAS/LAPACK use maps buffers: library start-up
numpy.linalg.lstsq(x, x[:, 0], rcond=None); numpy.corrcoef(x.T); numpy.percentile(x, 5); numpy.unique(x)


def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1])


with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # Linux >= 4.0: reset the peak-RSS mark (VmHWM) to the current RSS
base = status("VmRSS:")
if {which!r} == "bare":
    import contextlib, io
    with contextlib.redirect_stdout(io.StringIO()):
        pyulog.core.ULog({path!r})
else:
    read_ulog({path!r})
print(status("VmHWM:") - base)
"""


def _rss_kb(which: str, path: Path) -> int:
    """Peak resident-set growth (kB) of one call in a fresh interpreter (counts mapped file pages too)."""
    code = _RSS_CHILD.format(repo=str(REPO), which=which, path=str(path))
    return int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)


def bench(paths: list[Path], rounds: int) -> list[dict]:
    rows = []
    for path in paths:
        for fn in METHODS.values():  # warm caches and imports
            fn(path)
        times = {k: [] for k in METHODS}
        for _ in range(rounds):
            for k, fn in METHODS.items():
                times[k].append(time_call(fn, path))
        med = {k: statistics.median(v) for k, v in times.items()}
        size = path.stat().st_size
        mem = {k: traced_peak(METHODS[k], path) for k in ("bare", "flightlog")}
        rss = {k: _rss_kb(k, path) * 1024 for k in ("bare", "flightlog")}
        rows.append({
            "file": path.name, "size_mb": size / 1e6,
            **{f"{k}_ms": 1e3 * v for k, v in med.items()},
            "ratio_bare": med["flightlog"] / med["bare"], "ratio_filtered": med["flightlog"] / med["filtered"],
            "mem_bare_x": mem["bare"] / size, "mem_flightlog_x": mem["flightlog"] / size,
            "rss_bare_x": rss["bare"] / size, "rss_flightlog_x": rss["flightlog"] / size,
        })
        print(f"  {path.name}: done", file=sys.stderr)
    return rows


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("logs", nargs="*", type=Path)
    ap.add_argument("--rounds", type=int, default=7)
    args = ap.parse_args(argv)
    paths = args.logs or sorted((REPO.parent / "shared" / "logs" / "px4").glob("*.ulg"))
    if not paths:
        print("no ULog files given and none found in ../shared/logs/px4", file=sys.stderr)
        return 2
    rows = bench(paths, args.rounds)
    print(f"machine: {platform.machine()}, {platform.python_implementation()} {platform.python_version()}, "
          f"median of {args.rounds} interleaved rounds")
    print("| file | MB | pyulog bare ms | pyulog filtered ms | FlightLog ms | FlightLog/bare | FlightLog/filtered "
          "| tracemalloc peak bare / FlightLog (x file) | RSS growth bare / FlightLog (x file) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['file']} | {r['size_mb']:.2f} | {r['bare_ms']:.1f} | {r['filtered_ms']:.1f} | "
              f"{r['flightlog_ms']:.1f} | {r['ratio_bare']:.2f} | {r['ratio_filtered']:.2f} | "
              f"{r['mem_bare_x']:.2f} / {r['mem_flightlog_x']:.2f} | {r['rss_bare_x']:.2f} / {r['rss_flightlog_x']:.2f} |")
    worst_t = max(r["ratio_bare"] for r in rows)
    worst_m = max(max(r["mem_flightlog_x"], r["rss_flightlog_x"]) for r in rows)
    print(f"worst FlightLog/bare time ratio {worst_t:.2f} (target <= {TARGET_TIME_RATIO}); "
          f"worst FlightLog peak memory {worst_m:.2f} x file size (target <= {TARGET_MEMORY_RATIO})")
    return 0 if worst_t <= TARGET_TIME_RATIO and worst_m <= TARGET_MEMORY_RATIO else 1


if __name__ == "__main__":
    raise SystemExit(main())
