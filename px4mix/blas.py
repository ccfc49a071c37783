"""One BLAS thread for numpy work made of many small or skinny products.

gap's analysis and ident's per-axis fits multiply (N, 4) by (4, 6), batches of 64 x 64 blocks and small normal
equations thousands of times. OpenBLAS splits each product above ~2.6e5 multiply-adds over all cores; for these
shapes its threads cost more than they compute, and on a shared 2-core machine they spin against the other
processes. Measured on the 3-minute gap flight (diagnose_gap in one warm process, alternated, load 5.6-5.7):
7.0-8.4 CPU-s / 9.2-16.1 s wall with OpenBLAS's 2 threads, 3.3-3.5 CPU-s / 5.5-6.3 s with one
(BENCHMARKS.md "CLI start-up (session 5)").

The limit is scoped (threadpoolctl restores the host's setting on exit): a library does not change its host's
thread pools for good.
"""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from typing import TypeVar

F = TypeVar("F", bound=Callable)


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Run the block with the BLAS libraries loaded in this process (numpy's, scipy's) on one thread."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield


def with_one_blas_thread(fn: F) -> F:
    """Decorator form of ``one_blas_thread``."""
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with one_blas_thread():
            return fn(*args, **kwargs)
    return wrapper  # type: ignore[return-value]
