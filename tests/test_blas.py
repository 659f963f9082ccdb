"""BLAS threads are limited in one place, for a scope."""

import numpy as np
from threadpoolctl import threadpool_info, threadpool_limits

from formflight.blas import single_threaded


def _blas_threads() -> set[int]:
    return {d["num_threads"] for d in threadpool_info() if d["user_api"] == "blas"}


def test_single_threaded_limits_blas_and_restores_it():
    np.linalg.solve(np.eye(3), np.ones(3))  # BLAS loaded
    with threadpool_limits(limits=2, user_api="blas"):
        outer = _blas_threads()
        with single_threaded():
            assert _blas_threads() == {1}
        assert _blas_threads() == outer
