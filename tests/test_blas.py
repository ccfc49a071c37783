"""px4mix.blas: the one-thread BLAS scope that gap's analysis and ident's workers run in."""
import numpy as np
from threadpoolctl import threadpool_info

from px4mix.blas import one_blas_thread, with_one_blas_thread


def _blas_threads() -> list[int]:
    return [p["num_threads"] for p in threadpool_info() if p["user_api"] == "blas"]


def test_one_blas_thread_limits_inside_and_restores_after():
    np.ones((4, 4)) @ np.ones((4, 4))  # numpy's BLAS is loaded
    before = _blas_threads()
    assert before, "numpy's BLAS is not visible to threadpoolctl"
    with one_blas_thread():
        assert _blas_threads() == [1] * len(before)
    assert _blas_threads() == before


def test_decorator_limits_the_call_and_keeps_its_result_and_name():
    @with_one_blas_thread
    def f(a, *, b):
        """doc"""
        return a + b, _blas_threads()

    before = _blas_threads()
    total, inside = f(2, b=3)
    assert total == 5 and set(inside) == {1} and f.__name__ == "f" and f.__doc__ == "doc"
    assert _blas_threads() == before


def test_gap_entry_points_run_on_one_blas_thread():
    from px4mix.gap.diagnose import diagnose_gap, identify_vehicle

    assert hasattr(diagnose_gap, "__wrapped__") and hasattr(identify_vehicle, "__wrapped__")
