"""numpy's kernels without their wrappers' per-call checks, for the control loop's small arrays.

Each function here runs the same ufunc or LAPACK gufunc that the public numpy function it names
runs, on the same arrays, so the results are the public function's bit for bit; only the Python
around it (argument checks, dispatch, the error-state context) is cheaper or gone. For float64
arrays only. On a numpy without these internals the public functions are used.
"""

from __future__ import annotations

import numpy as np

__all__ = ["clip", "einsum", "cholesky", "inv", "solve1", "as_slice"]

try:
    from numpy._core.multiarray import c_einsum as _c_einsum
    from numpy._core.umath import clip as _um_clip
    from numpy.linalg import _umath_linalg

    _CHOL_LO, _INV, _SOLVE1 = _umath_linalg.cholesky_lo, _umath_linalg.inv, _umath_linalg.solve1
except (ImportError, AttributeError):  # pragma: no cover - another numpy layout
    _c_einsum = _um_clip = _CHOL_LO = _INV = _SOLVE1 = None


def _raise_not_pd(err, flag):
    raise np.linalg.LinAlgError("Matrix is not positive definite")


def _raise_singular(err, flag):
    raise np.linalg.LinAlgError("Singular matrix")


def cholesky(a: np.ndarray) -> np.ndarray:
    """``np.linalg.cholesky`` (lower) of a float64 stack (..., n, n): the same potrf call;
    LinAlgError if a matrix is not positive definite."""
    with np.errstate(call=_raise_not_pd, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _CHOL_LO(a, signature="d->d")


def inv(a: np.ndarray) -> np.ndarray:
    """``np.linalg.inv`` of a float64 stack (..., n, n): the same gesv call on the identity;
    LinAlgError if a matrix is singular."""
    with np.errstate(call=_raise_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _INV(a, signature="d->d")


def solve1(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(a, b)`` for a float64 matrix (n, n) and vector (n,): the same gesv call;
    LinAlgError if ``a`` is singular."""
    with np.errstate(call=_raise_singular, invalid="call", over="ignore", divide="ignore", under="ignore"):
        return _SOLVE1(a, b, signature="dd->d")


if _CHOL_LO is None:  # pragma: no cover - another numpy layout
    cholesky, inv = np.linalg.cholesky, np.linalg.inv

    def solve1(a, b):
        return np.linalg.solve(a, b)

#: ``np.einsum(..., optimize=False)`` (numpy's default): the C routine it calls
einsum = _c_einsum if _c_einsum is not None else np.einsum
#: ``np.clip(a, lo, hi)`` with both bounds given: the ufunc it calls
clip = _um_clip if _um_clip is not None else np.clip


def as_slice(idx) -> slice | np.ndarray:
    """``slice(a, a + n)`` if the int indices ``idx`` (n,) are a, a + 1, ..., else ``idx`` as an
    array: indexing by either reads the same entries (a slice without the gather)."""
    idx = np.asarray(idx)
    if idx.ndim == 1 and idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + int(idx.size))
    return idx
