"""Bit-for-bit reproducible numerics: BLAS results can differ in the last bits with the number of BLAS
threads (which the environment sets, e.g. Dask workers run with OPENBLAS_NUM_THREADS=1). The numerical
kernels whose results are written to files run with one BLAS thread, so outputs do not depend on it.

Setting the limit costs about a millisecond (threadpoolctl scans the loaded libraries), so it is set once
by the outermost call: nested calls (one per SVM inside a training loop) cost nothing."""

from __future__ import annotations

import contextlib
import functools
import threading

from threadpoolctl import threadpool_limits

_state = threading.local()
# threadpoolctl is not thread-safe: two threads setting or restoring limits at once can leave either with
# the other's (a live server's thread beside a training in the same process made the PCA differ in its
# last bits). Each thread sets its own limit, one at a time.
_lock = threading.Lock()


@contextlib.contextmanager
def blas_one_thread():
    depth = getattr(_state, "depth", 0)
    _state.depth = depth + 1
    try:
        if depth:
            yield
        else:
            with _lock:
                limit = threadpool_limits(limits=1, user_api="blas")
            try:
                yield
            finally:
                with _lock:
                    limit.restore_original_limits()
    finally:
        _state.depth = depth


def one_blas_thread(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        with blas_one_thread():
            return fn(*args, **kwargs)

    return wrapper
