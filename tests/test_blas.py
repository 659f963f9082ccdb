"""BLAS threads are limited in one place, for a scope."""

from threadpoolctl import threadpool_info, threadpool_limits

from formflight.blas import single_threaded


def _blas_threads() -> list[int]:
    return [d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"]


def test_single_threaded_limits_every_blas_and_restores_it():
    with threadpool_limits(limits=2, user_api="blas"):
        outer = _blas_threads()
        with single_threaded():
            inner = _blas_threads()
        assert _blas_threads() == outer
    assert inner and set(inner) == {1}  # every BLAS loaded (numpy's, scipy's) is limited
