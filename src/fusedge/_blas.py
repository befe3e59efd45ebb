"""Ground-floor helper: one BLAS thread while a reconstruction runs, safe when threads call at once.

threadpoolctl's limiter (``threadpool_limits.wrap``) restores on exit what it found on entry: with two
threads inside at once, the second finds the first's limit of 1 and, leaving last, restores that 1, so
the calling process keeps one BLAS thread for good. Here the first call in sets the limit and the last
one out restores what the first found (nested calls, a reconstruction calling the decoder, count too).
"""

from __future__ import annotations

import functools
import threading

from threadpoolctl import threadpool_limits

__all__ = ["one_blas_thread"]

_lock = threading.Lock()
_inside = 0        # calls inside, all threads
_limiter = None    # the first call's limiter (what it found), restored by the last out


def one_blas_thread(fn):
    """``fn`` run with one BLAS thread (OpenBLAS, MKL, ...), the caller's setting restored afterwards."""

    @functools.wraps(fn)
    def limited(*args, **kwargs):
        global _inside, _limiter
        with _lock:
            if _inside == 0:
                _limiter = threadpool_limits(limits=1, user_api="blas")
            _inside += 1
        try:
            return fn(*args, **kwargs)
        finally:
            with _lock:
                _inside -= 1
                if _inside == 0:
                    _limiter.restore_original_limits()
                    _limiter = None

    return limited
