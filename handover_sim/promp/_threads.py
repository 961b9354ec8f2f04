"""One BLAS thread around the ProMP core's small-matrix work, whatever the user's setting.

The core multiplies and factorises many matrices of 20-200 rows. On them OpenBLAS's threads cost
more than they give (their start-up and synchronisation dominate, and on a loaded machine a
spinning thread waits for a core): the EM of the handover's problem ran 3x slower with two
threads than with one on an idle 2-core machine, and 60x slower under load. `single_blas_thread`
sets every loaded BLAS library (numpy's and scipy's OpenBLAS) to one thread for the duration of
the decorated call and restores the caller's setting afterwards; a nested call costs two ctypes
calls per library. The results are those of a one-thread run.

The BLAS thread count is a process-wide setting: while a decorated call runs, BLAS work of other
Python threads runs on one thread too.
"""

from __future__ import annotations

import functools

import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, so that the controller below sees it)

__all__ = ["single_blas_thread"]

_LIBS = None


class _Lib:
    """get / set of one BLAS library's thread count: the library's own C functions when
    threadpoolctl exposes them (a ctypes call, ~0.1 us), else threadpoolctl's methods (~5 us)."""

    def __init__(self, ctl):
        self.get_num_threads, self.set_num_threads = ctl.get_num_threads, ctl.set_num_threads
        if getattr(ctl, "internal_api", None) == "openblas":
            try:
                get = ctl._get_symbol("openblas_get_num_threads")
                set_ = ctl._get_symbol("openblas_set_num_threads")
            except Exception:  # pragma: no cover - another threadpoolctl layout
                get = set_ = None
            if get is not None and set_ is not None:
                self.get_num_threads, self.set_num_threads = get, set_


def _blas_libs() -> list:
    global _LIBS
    if _LIBS is None:
        try:
            from threadpoolctl import ThreadpoolController
            _LIBS = [_Lib(c) for c in ThreadpoolController().lib_controllers if c.user_api == "blas"]
        except Exception:  # pragma: no cover - threadpoolctl missing or unable to read a library
            _LIBS = []
    return _LIBS


def single_blas_thread(f):
    """Decorator: run ``f`` with one BLAS thread, then restore the previous thread counts."""

    @functools.wraps(f)
    def wrapper(*args, **kwargs):
        libs = _LIBS if _LIBS is not None else _blas_libs()
        saved = [c.get_num_threads() for c in libs]
        if all(n == 1 for n in saved):
            return f(*args, **kwargs)
        for c, n in zip(libs, saved):
            if n != 1:
                c.set_num_threads(1)
        try:
            return f(*args, **kwargs)
        finally:
            for c, n in zip(libs, saved):
                if n != 1:
                    c.set_num_threads(n)

    return wrapper
