"""Bit-for-bit reproducible numerics: BLAS results can differ in the last bits with the number of BLAS
threads (which the environment sets, e.g. Dask workers run with OPENBLAS_NUM_THREADS=1). The numerical
kernels whose results are written to files run with one BLAS thread, so outputs do not depend on it."""

from __future__ import annotations

import functools

from threadpoolctl import threadpool_limits


def one_blas_thread(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with threadpool_limits(limits=1, user_api="blas"):
            return fn(*args, **kwargs)

    return wrapper
