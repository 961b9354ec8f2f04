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

`per_item` runs independent per-item work (the EM's per-demo posteriors) on a small pool of Python
threads instead: the posteriors' LAPACK calls go through ctypes (`promp._lapack`), which releases
the GIL while they run (scipy's f2py wrappers hold it), so two one-thread factorisations run at
once on two cores. Each item's arithmetic is the same code on the same inputs whichever thread
runs it, and every item writes its own output slots, so the results are those of the plain loop
bit for bit; only the wall time changes. `set_threads` chooses the pool's size: by default 2 where
the process may run on two or more CPUs, else 1 (the plain loop). Worker processes that already
share the cores (the LOOCV's and the sweep's pools) set 1.
"""

from __future__ import annotations

import functools
import itertools
import os
import threading

import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, so that the controller below sees it)

__all__ = ["single_blas_thread", "per_item", "set_threads", "get_threads"]

_LIBS = None


def _usable_cpus() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # pragma: no cover - not Linux
        return os.cpu_count() or 1


# two threads where two CPUs may run this process (`scripts/bench_threads.py` times both settings)
_N_THREADS = min(2, _usable_cpus())
_POOL = None
_POOL_SIZE = 0
_POOL_LOCK = threading.Lock()
_MIN_ITEMS = 4  # fewer items run in the calling thread (a hand-off costs ~50 us)
#: the EM's per-demo posteriors use the threads from this many weights (D N) on: below it the
#: hand-offs between threads cost more than the factorisations save (`scripts/bench_threads.py`
#: measures where)
MIN_ROWS = 200


def set_threads(n: int) -> int:
    """Set the number of Python threads of `per_item` (>= 1; 1: the plain loop). Returns the old
    value. A process-wide setting."""
    from handover_sim.errors import InvalidInputError

    global _N_THREADS
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise InvalidInputError(f"the number of threads must be an int >= 1, got {n!r}")
    old, _N_THREADS = _N_THREADS, n
    return old


def get_threads() -> int:
    """The number of Python threads `per_item` uses."""
    return _N_THREADS


def _pool(n: int):
    global _POOL, _POOL_SIZE
    with _POOL_LOCK:
        if _POOL is None or _POOL_SIZE < n:
            from concurrent.futures import ThreadPoolExecutor

            if _POOL is not None:
                _POOL.shutdown(wait=False)
            _POOL = ThreadPoolExecutor(max_workers=n, thread_name_prefix="promp")
            _POOL_SIZE = n
        return _POOL


def per_item(fn, n_items: int, parallel: bool = True) -> None:
    """Call ``fn(i)`` for i in 0..n_items-1, on up to `get_threads` threads (the caller's included;
    with ``parallel=False`` in the calling thread alone, the caller judging the items too small).

    ``fn`` must write only its own item's outputs; the order in which items run is not fixed. The
    BLAS thread setting of the caller (see `single_blas_thread`) holds in every thread. An
    exception in any item is raised here after all running items stopped.
    """
    n = min(_N_THREADS, n_items) if parallel else 1
    if n <= 1 or n_items < _MIN_ITEMS or threading.current_thread().name.startswith("promp"):
        for i in range(n_items):
            fn(i)
        return
    counter = itertools.count()  # next() on it is atomic under the GIL
    failed = []

    def run():
        try:
            while not failed:
                i = next(counter)
                if i >= n_items:
                    return
                fn(i)
        except BaseException as e:  # noqa: BLE001 - re-raised in the caller
            failed.append(e)

    futs = [_pool(n - 1).submit(run) for _ in range(n - 1)]
    run()
    for f in futs:
        f.result()
    if failed:
        raise failed[0]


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
