"""scipy's LAPACK routines on stacks of small matrices, in place, without the per-call wrapper.

The calibration factorises tens of thousands of small matrices (40-60 rows) per fit. Through scipy's
f2py wrappers (``scipy.linalg.lapack.dpotrf`` ...) every call parses its arguments, copies its
matrix into a fresh Fortran-ordered array (transposing a C-ordered one) and returns that array,
which the caller then copies where it wants it. The functions here call the same routines of
scipy's bundled LAPACK (the C function pointers that ``scipy.linalg.cython_lapack`` exports,
called through ctypes) in place on buffers the caller has already laid out in column-major order,
so the copies go and so does most of the wrapper's Python.

Layout: every function takes a stack ``a`` (M, n, n), C-contiguous in its last two axes, whose
``a[m]`` is the *column-major storage* of the matrix X_m it works on: X_m = a[m].T. A caller builds
X_m by writing X_m^T into a[m] (transposed writes in numpy, done for the whole stack), and reads the
result as a[m].T. Each routine then sees the same matrix entries in the same memory layout
(column-major, leading dimension n) and runs with the same arguments as under the f2py wrapper, so
the results are the wrapper's bit for bit (the tests compare them, on matrices at the different
alignments a stack gives). numpy's own gufuncs (``np.linalg.cholesky``) run another
OpenBLAS build, which need not give the same bits.

Without the pointers (another scipy layout, or ``USE_POINTERS = False``) each function calls the
f2py wrapper in place on the same buffer, one matrix at a time: the same results, more slowly.
Here: dpotrf (the calibration's small precisions) and dpotri (with dpotrf, the EM's per-demo
posteriors at 200-320 rows). At that size a call costs far more than the wrapper's Python, but the
f2py wrappers hold the GIL while LAPACK runs and ctypes releases it, so the EM's per-demo
posteriors can run on two threads at once (`promp._threads.per_item`). The calibration's dtrtri at
60 rows stays with its wrapper. For float64 arrays only.
"""

from __future__ import annotations

import ctypes

import numpy as np
from scipy.linalg import lapack

__all__ = ["USE_POINTERS", "potrf_lower", "potri_lower"]


def _pointers():
    """ctypes functions of scipy.linalg.cython_lapack's routines used here, or None."""
    try:
        from scipy.linalg import cython_lapack

        capi = cython_lapack.__pyx_capi__
        get_name = ctypes.pythonapi.PyCapsule_GetName
        get_name.restype, get_name.argtypes = ctypes.c_char_p, [ctypes.py_object]
        get_ptr = ctypes.pythonapi.PyCapsule_GetPointer
        get_ptr.restype, get_ptr.argtypes = ctypes.c_void_p, [ctypes.py_object, ctypes.c_char_p]
        out = {}
        # every argument is a pointer (the Fortran convention), passed as an address (a Python int)
        for name, n_args in (("dpotrf", 5), ("dpotri", 5)):
            cap = capi[name]
            out[name] = ctypes.CFUNCTYPE(None, *([ctypes.c_void_p] * n_args))(get_ptr(cap, get_name(cap)))
        return out
    except (ImportError, AttributeError, KeyError, TypeError, ValueError, OSError):  # pragma: no cover
        return None


_FN = _pointers()
#: whether the functions call the LAPACK pointers (else scipy's f2py wrappers; same results)
USE_POINTERS = _FN is not None

# the character arguments, in buffers that live as long as the module
_CHARS = {c: ctypes.create_string_buffer(c.encode()) for c in "L"}
_CHAR = {c: ctypes.addressof(b) for c, b in _CHARS.items()}


def _check(a: np.ndarray) -> tuple[int, int]:
    if a.ndim != 3 or a.shape[1] != a.shape[2] or a.dtype != np.float64 or a.strides[1:] != (8 * a.shape[2], 8):
        raise ValueError(f"expected a float64 stack (M, n, n), C-contiguous per matrix, got shape {a.shape}, "
                         f"dtype {a.dtype}, strides {a.strides}")
    return a.shape[0], a.shape[1]


def _loop(name: str, chars: tuple[str, ...], a: np.ndarray) -> np.ndarray:
    """Call LAPACK ``name`` (chars..., n, a[m], lda = n, info) on every matrix m in place;
    LAPACK's info per matrix."""
    M, n = _check(a)
    info = np.zeros(M, dtype=int)
    ints = (ctypes.c_int * 2)(n, 0)  # n (also lda) and info; one pair per call, so threads may share nothing
    n_addr = ctypes.addressof(ints)
    info_addr = n_addr + ctypes.sizeof(ctypes.c_int)
    args = tuple(_CHAR[c] for c in chars)
    fn = _FN[name]
    base, step = a.ctypes.data, a.strides[0]
    for m in range(M):
        fn(*args, n_addr, base + m * step, n_addr, info_addr)
        info[m] = ints[1]
    return info


def potrf_lower(a: np.ndarray) -> np.ndarray:
    """Cholesky factors L_m (L_m L_m^T = X_m) in place, LAPACK dpotrf "L", as
    ``lapack.dpotrf(X_m, lower=1, clean=0)``.

    a : (M, n, n), a[m] = X_m^T, X_m symmetric positive definite (its lower triangle is read, which
        a[m] holds in its upper triangle). On return the upper triangle of a[m] holds L_m^T (its
        strict lower triangle is untouched): L_m = np.tril(a[m].T). Where info[m] != 0, a[m]
        holds dpotrf's partial result.

    Returns info (M,) int: 0, or k > 0 if the leading minor k of X_m is not positive definite.
    """
    if USE_POINTERS:
        return _loop("dpotrf", ("L",), a)
    M, _ = _check(a)
    info = np.zeros(M, dtype=int)
    for m in range(M):
        _, info[m] = lapack.dpotrf(a[m].T, lower=1, clean=0, overwrite_a=1)  # in place on the F-ordered view
    return info


def potri_lower(a: np.ndarray) -> np.ndarray:
    """Inverses X_m^-1 from the Cholesky factors in place, LAPACK dpotri "L", as
    ``lapack.dpotri(L_m, lower=1)``.

    a : (M, n, n), a[m] = the column-major storage of a matrix whose lower triangle is L_m (as
        `potrf_lower` leaves it: a[m]'s upper triangle holds L_m^T). On return the upper triangle
        of a[m] holds the lower triangle of X_m^-1 (transposed: X_m^-1's lower triangle is
        np.tril(a[m].T)); the strict lower triangle of a[m] is untouched.

    Returns info (M,) int: 0, or k > 0 if L_m[k-1, k-1] is zero.
    """
    if USE_POINTERS:
        return _loop("dpotri", ("L",), a)
    M, _ = _check(a)
    info = np.zeros(M, dtype=int)
    for m in range(M):
        _, info[m] = lapack.dpotri(a[m].T, lower=1, overwrite_c=1)  # in place on the F-ordered view
    return info
