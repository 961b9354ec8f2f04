"""Gaussian numerics: Cholesky with escalating jitter, log-determinants, log-sum-exp, sampling.

No explicit inverses of covariances are formed except through their Cholesky factors
(`inv_from_chol`), which the information-form updates of the EM and the online predictor need.
"""

from __future__ import annotations

import warnings

import numpy as np
import scipy.linalg
import scipy.special

from handover_sim.errors import InvalidInputError, NotPositiveDefiniteError

__all__ = [
    "JitterWarning",
    "as_rng",
    "chol",
    "chol_batched",
    "logdet_from_chol",
    "inv_from_chol",
    "logsumexp",
    "sample_mvn",
    "symmetrize",
]


class JitterWarning(RuntimeWarning):
    """A covariance needed diagonal jitter to be factorised."""


def as_rng(rng) -> np.random.Generator:
    """Turn None / an int seed / a Generator into a Generator (no global state)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        if rng is not None and rng < 0:
            raise InvalidInputError(f"rng seed must be an int >= 0, got {int(rng)}")
        return np.random.default_rng(rng)
    raise InvalidInputError(f"rng must be None, an int seed or a numpy Generator, got {type(rng).__name__}")


def symmetrize(A: np.ndarray) -> np.ndarray:
    """(A + A^T) / 2 over the last two axes."""
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def chol(A: np.ndarray, *, what: str = "covariance", max_tries: int = 10) -> np.ndarray:
    """Lower Cholesky factor of a symmetric matrix, adding escalating diagonal jitter if needed.

    Parameters
    ----------
    A : ndarray, shape (n, n)
    what : str
        Name used in warnings / errors.

    Returns
    -------
    L : ndarray, shape (n, n), lower triangular, L @ L.T = A (+ jitter I).

    Raises
    ------
    NotPositiveDefiniteError
        If A (or A + the largest jitter) is not positive definite or not finite.
    """
    A = np.asarray(A, dtype=float)
    if not np.all(np.isfinite(A)):
        raise NotPositiveDefiniteError(f"{what} has non-finite entries")
    try:
        return np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        pass
    scale = float(np.mean(np.abs(np.diag(A)))) or 1.0
    jitter = 1e-12 * scale
    for _ in range(max_tries):
        try:
            L = np.linalg.cholesky(A + jitter * np.eye(A.shape[0]))
        except np.linalg.LinAlgError:
            jitter *= 10.0
            continue
        warnings.warn(f"{what} was not positive definite; added jitter {jitter:.3g} to its diagonal",
                      JitterWarning, stacklevel=2)
        return L
    raise NotPositiveDefiniteError(
        f"{what} of size {A.shape[0]} is not positive definite even with jitter {jitter / 10:.3g} "
        f"(min diagonal {np.min(np.diag(A)):.3g})")


def chol_batched(A: np.ndarray, *, what: str = "covariance") -> np.ndarray:
    """Cholesky factors of a stack (..., n, n); falls back to `chol` per matrix on failure."""
    try:
        return np.linalg.cholesky(A)
    except np.linalg.LinAlgError:
        flat = A.reshape(-1, A.shape[-2], A.shape[-1])
        return np.stack([chol(a, what=what) for a in flat]).reshape(A.shape)


def logdet_from_chol(L: np.ndarray) -> np.ndarray:
    """log det(L L^T) = 2 sum log diag L, over a stack (..., n, n)."""
    return 2.0 * np.sum(np.log(np.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


def inv_from_chol(L: np.ndarray) -> np.ndarray:
    """(L L^T)^{-1} from a lower Cholesky factor, by two triangular solves (symmetrized)."""
    n = L.shape[0]
    Linv = scipy.linalg.solve_triangular(L, np.eye(n), lower=True, check_finite=False)
    return symmetrize(Linv.T @ Linv)


def logsumexp(a, axis=None):
    """Stable log(sum(exp(a)))."""
    return scipy.special.logsumexp(a, axis=axis)


def sample_mvn(mean: np.ndarray, cov: np.ndarray, n: int, rng) -> np.ndarray:
    """n draws from N(mean, cov), shape (n, P); uses rng.standard_normal((n, P)) @ L^T + mean."""
    mean = np.atleast_1d(np.asarray(mean, dtype=float))
    cov = np.atleast_2d(np.asarray(cov, dtype=float))
    L = chol(cov, what="phase covariance")
    z = as_rng(rng).standard_normal((int(n), mean.shape[0]))
    return mean + z @ L.T


def mvn_logpdf(x: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x_i; mean, cov) for the rows x_i of x (n, P); Cholesky solve, no inverse."""
    x = np.atleast_2d(np.asarray(x, dtype=float))
    mean = np.atleast_1d(np.asarray(mean, dtype=float))
    L = chol(np.atleast_2d(np.asarray(cov, dtype=float)), what="phase covariance")
    r = scipy.linalg.solve_triangular(L, (x - mean).T, lower=True, check_finite=False)  # (P, n)
    P = mean.shape[0]
    return -0.5 * np.sum(r * r, axis=0) - float(logdet_from_chol(L)) / 2 - 0.5 * P * np.log(2 * np.pi)
