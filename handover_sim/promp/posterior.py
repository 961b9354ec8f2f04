"""The per-sample pieces of inference (eq. 12-13, 19-22) that `infer.OnlinePredictor` combines.

- `Prediction`: the moment-matched predictive distribution a prediction returns (eq. 23-26).
- `Conditioner`: the prior N(mu_w, Sigma_w) restricted to the observed DoFs' weight block o, with
  the linear map J of the other weights on it.
- `PhaseGrid`: each phase sample's phase and basis rows on the time grid k dt, evaluated lazily.
- `phase_posterior`: per sample, the evidence p(D | alpha_j) and the posterior of w_o, information form.
- `check_dims`, `parse_via_items`, `flat_via`: validation of DoF lists and via points at the boundary.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.promp.gaussian import chol, chol_batched, inv_from_chol, logdet_from_chol, symmetrize

__all__ = ["Prediction", "Conditioner", "PhaseGrid", "phase_posterior", "check_dims", "parse_via_items",
           "flat_via", "block_idx", "LOG2PI"]

LOG2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class Prediction:
    """A moment-matched predictive distribution over a trajectory (eq. 23-26).

    Attributes
    ----------
    t : (T,) time of each row from the movement start (s), row k at k * dt
    dt : float, step (s)
    mean : (T, D) predictive mean (NaN for DoFs not computed, see `out_dims`)
    var : (T, D) predictive variance of an observation, including the noise sigma_d^2 (eq. 26), >= 0
    cov : (T, D, D) or None, per-step covariance across DoFs (only with return_cov=True)
    duration : float, posterior-mean duration (s)
    durations : (S,) duration of each phase sample (s)
    phase_samples : (S, P) sampled phase parameters alpha_j
    weights : (S,) normalised p(alpha_j | D) (eq. 19)
    log_weights : (S,) log of `weights`
    log_evidence : float, log mean_j p(D | alpha_j) (eq. 20); 0 with no observation
    alpha_mean : (P,) posterior-mean phase parameters
    z_mean : (T,) posterior-mean phase on the grid
    n_observed : int, number of observed rows
    """

    t: np.ndarray
    dt: float
    mean: np.ndarray
    var: np.ndarray
    cov: np.ndarray | None
    duration: float
    durations: np.ndarray
    phase_samples: np.ndarray
    weights: np.ndarray
    log_weights: np.ndarray
    log_evidence: float
    alpha_mean: np.ndarray
    z_mean: np.ndarray
    n_observed: int


def block_idx(dims, N: int) -> np.ndarray:
    return np.concatenate([d * N + np.arange(N) for d in dims]) if len(dims) else np.zeros(0, int)


class Conditioner:
    """Prior N(mu_w, Sigma_w) restricted to the observed DoFs' block o, with the linear map J."""

    def __init__(self, mu: np.ndarray, Sigma: np.ndarray, N: int, dims: tuple):
        self.N = N
        self.dims = dims
        oi = block_idx(dims, N)
        self.mu = mu
        self.mu_o = mu[oi]
        S_oo = Sigma[np.ix_(oi, oi)]
        self.S_oo = S_oo
        L = chol(S_oo, what="observed block of Sigma_w")
        self.Lam_oo = inv_from_chol(L)
        self.logdet_oo = float(logdet_from_chol(L))
        self.h0 = self.Lam_oo @ self.mu_o
        self.J = Sigma[:, oi] @ self.Lam_oo  # (D N, oN)
        self.S_cond = symmetrize(Sigma - self.J @ Sigma[oi, :])  # Sigma_{.|o}
        self.S_cond_blocks = np.stack([self.S_cond[d * N:(d + 1) * N, d * N:(d + 1) * N]
                                       for d in range(mu.shape[0] // N)])


class PhaseGrid:
    """Phase and basis of each sample on the time grid k dt, k = 0..n_max-1 (z held afterwards).

    ``Z`` has all n_max rows; the basis only the first ``n_store`` (the rows up to the last change
    of any sample's z, plus one): later rows equal row n_store - 1, so indices are clamped with
    :meth:`clamp` (most rows of a long grid lie past every sample's end). The basis rows are
    evaluated when first asked for (:meth:`psi`, :meth:`psi_row`): a running prediction reads the
    rows seen so far and the next few, seldom the whole grid.
    """

    _CHUNK = 16  # rows evaluated at least per extension (a resampled predictor lives ~10 rows)

    def __init__(self, phase, basis, alphas: np.ndarray, dt: float, n_max: int):
        self.n_max = n_max
        self.Z = Z = phase.z(alphas, n_max, dt)  # (S, n_max)
        self._last = last = Z[:, -1]
        self._moving = moving = Z != last[:, None]
        col = np.flatnonzero(moving.any(axis=0))
        self.n_store = n = int(col[-1]) + 2 if col.size else 1
        self._basis = basis
        self._Psi = np.empty((Z.shape[0], n, basis.n_basis))  # rows [0, _done) evaluated
        self._done = 0
        self._psi_last = None

    def _extend(self, r: int) -> None:
        """Evaluate the basis rows up to row r - 1 (a sample's rows after its z stopped moving take
        its final value; each row is computed exactly as if all were computed at once)."""
        a, n = self._done, self.n_store
        b = min(n, max(r, a + self._CHUNK))
        if self._psi_last is None:
            self._psi_last = self._basis(self._last)[:, None, :]
        P = self._Psi[:, a:b]
        mv = self._moving[:, a:b]
        if mv.all():  # every sample still moving in these rows (the common chunk): no gather
            P[:] = self._basis(self.Z[:, a:b])
        else:
            P[:] = self._psi_last
            P[mv] = self._basis(self.Z[:, a:b][mv])
        self._done = b

    @property
    def Psi(self) -> np.ndarray:
        """The basis of every stored row, (S, n_store, N)."""
        if self._done < self.n_store:
            self._extend(self.n_store)
        return self._Psi

    def psi(self, r: int) -> np.ndarray:
        """The stored basis array with at least rows 0..min(r, n_store) - 1 evaluated."""
        if r > self._done:
            self._extend(min(r, self.n_store))
        return self._Psi

    def psi_rows(self, idx, rows) -> np.ndarray:
        """Basis of samples ``idx`` at grid rows ``rows`` (int or int array, clamped)."""
        k = self.clamp(rows)
        return self.psi(int(np.max(k)) + 1)[idx, k]

    def clamp(self, k):
        """Row index (int or int array) into the stored basis."""
        return np.minimum(k, self.n_store - 1)

    def rows(self, idx, T: int):
        """Z (s, T), Psi (s, T, N) for samples idx, rows 0..T-1 (last row repeated past n_max)."""
        if T <= self.n_max:
            Z = self.Z[idx, :T]
        else:
            Z = np.concatenate([self.Z[idx], np.repeat(self.Z[idx, -1:], T - self.n_max, axis=1)], axis=1)
        Psi = self.psi(T)
        if T <= self.n_store:
            return Z, Psi[idx, :T]
        P = Psi[idx]
        return Z, np.concatenate([P, np.repeat(P[:, -1:], T - self.n_store, axis=1)], axis=1)


def phase_posterior(cond: Conditioner, A, b, c, n, noise_o):
    """Per-sample log p(D | alpha_j) (eq. 20-22) and posterior of w_o (eq. 12-13), information form.

    A (S, o, N, N), b (S, o, N), c (o,), n (o,), noise_o (o,).
    Returns ll (S,), m_post (S, oN), Linv (S, oN, oN) with P_j^{-1} = Linv^T Linv.
    """
    S, o, N = b.shape
    P = np.broadcast_to(cond.Lam_oo, (S, o * N, o * N)).copy()
    for k in range(o):
        P[:, k * N:(k + 1) * N, k * N:(k + 1) * N] += A[:, k] / noise_o[k]  # eq. (12)
    h = cond.h0 + (b / noise_o[None, :, None]).reshape(S, o * N)  # eq. (13)
    L = chol_batched(P, what="posterior precision of the observed weights")
    Linv = np.linalg.inv(L)
    m_post = np.einsum("sji,sj->si", Linv, np.einsum("sij,sj->si", Linv, h))
    m = cond.mu_o.reshape(o, N)
    Am = np.einsum("sknm,km->skn", A, m)
    r = c[None] - 2.0 * np.einsum("kn,skn->sk", m, b) + np.einsum("kn,skn->sk", m, Am)
    cv = ((b - Am) / noise_o[None, :, None]).reshape(S, o * N)
    y = np.einsum("sij,sj->si", Linv, cv)
    quad = np.sum(r / noise_o, axis=1) - np.sum(y * y, axis=1)
    logdet = float(np.sum(n * np.log(noise_o))) + cond.logdet_oo + logdet_from_chol(L)
    ll = -0.5 * (float(np.sum(n)) * LOG2PI + logdet + quad)  # log N(D; mu_D, Sigma_D), eq. (21)-(22)
    return ll, m_post, Linv


def check_dims(dims, D: int, what: str = "dims") -> tuple:
    """``dims`` as a tuple of distinct DoF indices in [0, D) (None: all D), else a named error."""
    if dims is None:
        return tuple(range(D))
    if type(dims) in (list, tuple) and dims and all(type(d) is int for d in dims):
        dl = list(dims)  # fast path for the common call; same checks below
    else:
        try:
            dl = [int(d) for d in np.atleast_1d(np.asarray(dims))]
            ok = all(float(d) == int(d) for d in np.atleast_1d(np.asarray(dims)))
        except (TypeError, ValueError):
            raise InvalidInputError(f"{what} must be a list of DoF indices in [0, {D}), got {dims!r}")
        if not ok or not dl:
            raise InvalidInputError(f"{what} must be a non-empty list of int DoF indices, got {dims!r}")
    if any(d < 0 or d >= D for d in dl):
        raise InvalidInputError(f"{what} must lie in [0, {D}) for a {D}-DoF model, got {dl}")
    if len(set(dl)) != len(dl):
        raise InvalidInputError(f"{what} must not repeat a DoF, got {dl}")
    return tuple(dl)


def parse_via_items(via, D: int) -> list:
    """[(t, dims, values, var)] -> validated list of (t float, dims tuple, values (n,), var (n,))."""
    out = []
    if via is None:
        return out
    for item in via:
        if len(item) != 4:
            raise InvalidInputError(f"each via entry must be (t_seconds, dims, values, var), got {item!r}")
        t, dv, vals, var = item
        dv = check_dims(dv, D, "via dims")
        try:
            t = float(t)
            vals = np.array(vals, dtype=float)  # copies: the caller's arrays are never kept
            var = np.array(var, dtype=float)
        except (TypeError, ValueError):
            raise InvalidInputError(f"via entry needs a float t, float values and var, got {item!r}")
        if vals.ndim == 0:
            vals = vals.reshape(1)
        if var.ndim == 0:
            var = np.full(len(dv), float(var))
        if vals.shape != (len(dv),) or var.shape != (len(dv),):
            raise ShapeError(f"via values and var must have shape ({len(dv)},), got {vals.shape}, {var.shape}")
        if not (np.isfinite(t) and t >= 0 and np.isfinite(vals).all() and np.isfinite(var).all()
                and (var >= 0).all()):
            raise InvalidInputError(f"via entry needs finite t >= 0, finite values and var >= 0, got {item!r}")
        out.append((t, dv, vals, var))
    return out


def flat_via(items) -> list:
    """Items of `parse_via_items` -> list of (t, dim, value, var) scalars."""
    return [(t, d, v, s) for t, dv, vals, var in items for d, v, s in zip(dv, vals.tolist(), var.tolist())]
