"""Phase posterior and moment-matched prediction (eq. 19-26), batch and online.

For each phase sample alpha_j the observed DoFs' rows give sufficient statistics per observed DoF
(A_jd = sum_k psi_jk psi_jk^T, b_jd = sum_k psi_jk y_kd over the rows where DoF d is observed);
the evidence p(D | alpha_j) (eq. 20-22) and the weight posterior (eq. 12-13) are computed in
information form on the observed DoFs' weight block o only (|o| = len(dims) * N), and the other
DoFs follow linearly from the Gaussian prior: w = mu + J (w_o - mu_o) + eps, J = Sigma_{:,o} Sigma_oo^{-1}.
`OnlinePredictor.update` adds one row to the statistics (cost independent of the number of rows so
far); `ProMP.predict` builds the same statistics in one pass and runs the same posterior code.
Samples whose normalised weight is below `WEIGHT_SKIP` (1e-12) are skipped in the mixture (eq. 23-24);
the error this makes is below 1e-12 times the spread of the per-sample means.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.promp.gaussian import (
    chol, chol_batched, inv_from_chol, logdet_from_chol, logsumexp, symmetrize)

__all__ = ["Prediction", "OnlinePredictor", "WEIGHT_SKIP"]

WEIGHT_SKIP = 1e-12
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


def _block_idx(dims, N: int) -> np.ndarray:
    return np.concatenate([d * N + np.arange(N) for d in dims]) if len(dims) else np.zeros(0, int)


class _Conditioner:
    """Prior N(mu_w, Sigma_w) restricted to the observed DoFs' block o, with the linear map J."""

    def __init__(self, mu: np.ndarray, Sigma: np.ndarray, N: int, dims: tuple):
        self.N = N
        self.dims = dims
        oi = _block_idx(dims, N)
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


class _Grid:
    """Phase and basis of each sample on the time grid k dt, k = 0..n_max-1 (z held afterwards)."""

    def __init__(self, phase, basis, alphas: np.ndarray, dt: float, n_max: int):
        self.n_max = n_max
        self.Z = phase.z(alphas, n_max, dt)  # (S, n_max)
        self.Psi = basis(self.Z)  # (S, n_max, N)

    def rows(self, idx, T: int):
        """Z (s, T), Psi (s, T, N) for samples idx, rows 0..T-1 (last row repeated past n_max)."""
        if T <= self.n_max:
            return self.Z[idx, :T], self.Psi[idx, :T]
        extra = T - self.n_max
        Z = np.concatenate([self.Z[idx], np.repeat(self.Z[idx, -1:], extra, axis=1)], axis=1)
        Psi = np.concatenate([self.Psi[idx], np.repeat(self.Psi[idx, -1:], extra, axis=1)], axis=1)
        return Z, Psi


def _phase_posterior(cond: _Conditioner, A, b, c, n, noise_o):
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


def _check_dims(dims, D: int, what: str = "dims") -> tuple:
    if dims is None:
        return tuple(range(D))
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


def _parse_via(via, D: int):
    """[(t, dims, values, var)] -> list of (t, dim, value, var) scalars."""
    out = []
    if via is None:
        return out
    for item in via:
        if len(item) != 4:
            raise InvalidInputError(f"each via entry must be (t_seconds, dims, values, var), got {item!r}")
        t, dv, vals, var = item
        dv = _check_dims(dv, D, "via dims")
        vals = np.atleast_1d(np.asarray(vals, dtype=float))
        var = np.broadcast_to(np.asarray(var, dtype=float), (len(dv),)) if np.ndim(var) == 0 \
            else np.asarray(var, dtype=float)
        if vals.shape != (len(dv),) or var.shape != (len(dv),):
            raise ShapeError(f"via values and var must have shape ({len(dv)},), got {vals.shape}, {var.shape}")
        if not np.isfinite(t) or t < 0 or not np.all(np.isfinite(vals)) or not np.all(np.isfinite(var)) \
                or np.any(var < 0):
            raise InvalidInputError(f"via entry needs finite t >= 0, finite values and var >= 0, got {item!r}")
        for d, v, s in zip(dv, vals, var):
            out.append((float(t), d, float(v), float(s)))
    return out


class OnlinePredictor:
    """Incremental phase estimation and prediction (Sec. III-C), created by `ProMP.online`.

    Keeps, per phase sample, the sufficient statistics of the observed DoFs; `update` costs
    O(S |dims| N^2) whatever the number of rows so far. `predict` equals `ProMP.predict` on the
    same rows and samples.
    """

    def __init__(self, model, dims: tuple, alphas: np.ndarray, dt: float, *, fixed: bool = False):
        self._model = model
        self.dims = dims
        self.dt = float(dt)
        self.alphas = alphas
        self._fixed = fixed
        N = model.n_basis
        self._N = N
        self._cond = model._conditioner(dims)
        self._noise_o = model.noise_var_[list(dims)]
        self.n_max = model._max_steps(dt)
        self._grid = _Grid(model.phase_, model.basis_, alphas, dt, self.n_max)
        self.durations = model.phase_.durations(alphas, dt)
        S = alphas.shape[0]
        # per-sample Gaussian posterior over the observed DoFs' weights w_o, and log p(D | alpha_j)
        self._m = np.broadcast_to(self._cond.mu_o, (S, self._cond.mu_o.shape[0])).copy()
        self._C = np.broadcast_to(self._cond.S_oo, (S,) + self._cond.S_oo.shape).copy()
        self._ll = np.zeros(S)
        self.n_observed = 0
        self._post = None

    # -- observations -----------------------------------------------------------------------
    def _check_rows(self, Y: np.ndarray, what: str) -> None:
        if not np.all(np.isfinite(Y) | np.isnan(Y)):
            raise InvalidInputError(f"{what} must be finite or NaN (unobserved); got inf")

    def update(self, y) -> None:
        """Add one time step.

        Parameters
        ----------
        y : array_like, shape (len(dims),)
            Observation of the observed DoFs at row `n_observed`; NaN entries are occluded.
        """
        y = np.asarray(y, dtype=float)
        if y.shape != (len(self.dims),):
            raise ShapeError(f"update expects shape ({len(self.dims)},) for dims {list(self.dims)}, got {y.shape}")
        self._check_rows(y, "observation")
        k = self.n_observed
        if k >= self.n_max:
            raise InvalidInputError(
                f"observation row {k} is past the longest duration the model allows "
                f"({self._model.max_duration_:.3f} s = {self.n_max} rows at dt {self.dt})")
        mask = ~np.isnan(y)
        if mask.any():
            psi = self._grid.Psi[:, k]  # (S, N)
            N = self._N
            for i in np.flatnonzero(mask):
                # one scalar observation y_i = psi^T w_i + eps: exact sequential Gaussian update of
                # every sample's posterior (eq. 12-13) and of log p(D | alpha_j) (eq. 20-22) by the
                # chain rule p(D) = prod_k p(y_k | y_<k)
                sl = slice(i * N, (i + 1) * N)
                Cu = np.matmul(self._C[:, :, sl], psi[:, :, None])[:, :, 0]  # (S, oN)
                s_ = np.einsum("sn,sn->s", Cu[:, sl], psi) + self._noise_o[i]
                e = y[i] - np.einsum("sn,sn->s", self._m[:, sl], psi)
                self._ll += -0.5 * (LOG2PI + np.log(s_) + e * e / s_)
                self._m += Cu * (e / s_)[:, None]
                self._C -= (Cu[:, :, None] * Cu[:, None, :]) / s_[:, None, None]
        self.n_observed = k + 1
        self._post = None

    def _set_batch(self, Y: np.ndarray) -> None:
        """All rows at once (used by ProMP.predict): the same statistics in one pass."""
        m = Y.shape[0]
        if m > self.n_max:
            raise InvalidInputError(
                f"{m} observed rows exceed the longest duration the model allows "
                f"({self._model.max_duration_:.3f} s = {self.n_max} rows at dt {self.dt})")
        self._check_rows(Y, "observed")
        mask = ~np.isnan(Y)
        Y0 = np.where(mask, Y, 0.0)
        Psi = self._grid.Psi[:, :m]  # (S, m, N)
        S, o, N = Psi.shape[0], Y.shape[1], self._N
        A = np.empty((S, o, N, N))
        cache = {}
        for i in range(o):
            key = mask[:, i].tobytes()
            if key not in cache:
                Pm = Psi[:, mask[:, i]]
                cache[key] = np.matmul(np.swapaxes(Pm, 1, 2), Pm)
            A[:, i] = cache[key]
        b = np.einsum("smn,mi->sin", Psi, Y0)
        c = np.sum(Y0 * Y0, axis=0)
        n = mask.sum(axis=0).astype(float)
        ll, m_post, Linv = _phase_posterior(self._cond, A, b, c, n, self._noise_o)
        self._ll = ll
        self._m = m_post
        self._C = np.matmul(np.swapaxes(Linv, 1, 2), Linv)
        self.n_observed = m
        self._post = None

    # -- inference --------------------------------------------------------------------------
    def _posterior(self):
        if self._post is None:
            ll = self._ll
            S = ll.shape[0]
            logw = np.zeros(1) if self._fixed else ll - logsumexp(ll)  # eq. (19)
            log_ev = float(logsumexp(ll) - np.log(S))
            self._post = (ll, logw, log_ev)
        return self._post

    def predict(self, *, horizon: int | None = None, via=None, out_dims=None,
                return_cov: bool = False, return_var: bool = True) -> Prediction:
        """Moment-matched prediction (eq. 23-26) from the rows seen so far.

        Parameters
        ----------
        horizon : int, optional
            Number of output rows (default: enough to cover the durations of the samples that
            carry weight, and at least the rows observed).
        via : list of (t_seconds, dims, values, var), optional
            Extra Gaussian observations of any DoFs at time t (row round(t / dt)), applied to
            every sample's weight posterior AFTER the phase weighting (they do not change weights).
        out_dims : list of int, optional
            DoFs to compute (default all); the others are NaN in mean / var / cov.
        return_cov : bool
            Also return the (T, D, D) per-step covariance across the output DoFs.
        return_var : bool
            False skips the variance (var is then all NaN): the mean alone is much cheaper.
        """
        model = self._model
        D, N = model.n_dofs, self._N
        out = _check_dims(out_dims, D, "out_dims")
        vias = _parse_via(via, D)
        ll, logw, log_ev = self._posterior()
        w_all = np.exp(logw)
        act = np.flatnonzero(w_all >= WEIGHT_SKIP)
        w = w_all[act] / np.sum(w_all[act])
        durs = self.durations
        if horizon is None:
            T = int(np.max(np.ceil(durs[act] / self.dt - 1e-9))) + 1
            T = max(min(T, self.n_max), self.n_observed, 1)
        else:
            if not isinstance(horizon, (int, np.integer)) or horizon < 1:
                raise InvalidInputError(f"horizon must be an int >= 1 rows, got {horizon!r}")
            T = int(horizon)
        Z, Psi = self._grid.rows(act, T)  # (Sa, T), (Sa, T, N)
        # rows after every active sample's phase stopped changing (held at 1) are all equal to the
        # last changing row: compute T_eff rows and repeat the last one (exact, saves the tail)
        changing = np.flatnonzero(np.any(Z[:, 1:] != Z[:, :-1], axis=0))
        T_eff = int(changing[-1]) + 2 if changing.size else 1
        rep = np.minimum(np.arange(T), T_eff - 1)
        Psi = Psi[:, :T_eff]
        cond = self._cond
        U = list(out) + sorted({d for _, d, _, _ in vias} - set(out))
        Ui = _block_idx(U, N)
        dm = self._m[act] - cond.mu_o  # (Sa, oN)
        mu_U = cond.mu[Ui] + dm @ cond.J[Ui].T  # w = mu + J (w_o - mu_o), (Sa, UN)
        nu = len(U)
        no = len(out)
        if not (return_var or return_cov or vias):
            blocks = None
        elif vias or return_cov:
            JC = np.matmul(cond.J[Ui], self._C[act])  # J C, (Sa, UN, oN)
            Sig = symmetrize(cond.S_cond[np.ix_(Ui, Ui)] + np.matmul(JC, cond.J[Ui].T))  # (Sa, UN, UN)
            if vias:
                mu_U, Sig = self._apply_via(vias, U, act, mu_U, Sig)
            Sig4 = Sig.reshape(-1, nu, N, nu, N)
            blocks = np.stack([Sig4[:, p, :, p, :] for p in range(no)], axis=1)
        else:
            JC = np.matmul(cond.J[Ui], self._C[act])  # J C, (Sa, UN, oN)
            blocks = np.empty((len(act), no, N, N))
            for p in range(no):
                Jp = cond.J[Ui[p * N:(p + 1) * N]]  # (N, oN)
                blocks[:, p] = cond.S_cond_blocks[out[p]] + np.matmul(JC[:, p * N:(p + 1) * N], Jp.T)
        mu_out = mu_U.reshape(-1, nu, N)[:, :no]  # (Sa, no, N)
        means = np.matmul(Psi, np.swapaxes(mu_out, 1, 2))  # eq. (25), (Sa, T, no)
        # psi^T Sigma_dd psi for every row and DoF: one batched product, then a row-wise dot
        mean = np.einsum("s,std->td", w, means)  # eq. (23)
        dev = means - mean[None]
        noise_out = model.noise_var_[list(out)]
        if return_var or return_cov:
            Y = np.matmul(Psi[:, None], blocks)  # (Sa, no, T, N)
            vars_ = np.maximum(np.einsum("sptn,stn->stp", Y, Psi), 0.0)  # eq. (26) without the noise
            var = np.einsum("s,std->td", w, vars_ + dev * dev) + noise_out  # eq. (24) diagonal
        else:
            var = np.full_like(mean, np.nan)
        mean, var = mean[rep], var[rep]
        mean_full = np.full((T, D), np.nan)
        var_full = np.full((T, D), np.nan)
        mean_full[:, list(out)] = mean
        var_full[:, list(out)] = var if not return_var and not return_cov else np.maximum(var, 0.0)
        cov_full = None
        if return_cov:
            no = len(out)
            Sig_oo = Sig4[:, :no, :, :no, :]  # (Sa, no, N, no, N)
            C = np.einsum("stn,sdnem,stm->stde", Psi, Sig_oo, Psi)
            C = np.einsum("s,stde->tde", w, C + dev[:, :, :, None] * dev[:, :, None, :])
            C = (symmetrize(C) + np.diag(noise_out)[None])[rep]
            cov_full = np.full((T, D, D), np.nan)
            cov_full[np.ix_(np.arange(T), list(out), list(out))] = C
        return Prediction(
            t=np.arange(T) * self.dt, dt=self.dt, mean=mean_full, var=var_full, cov=cov_full,
            duration=float(np.sum(w * durs[act])), durations=durs.copy(),
            phase_samples=self.alphas.copy(), weights=w_all, log_weights=logw.copy(),
            log_evidence=log_ev, alpha_mean=w @ self.alphas[act], z_mean=w @ Z,
            n_observed=int(self.n_observed))

    def _apply_via(self, vias, U, act, mu_U, Sig):
        """Kalman update of each sample's Gaussian over w_U with the via observations."""
        N = self._N
        pos = {d: p for p, d in enumerate(U)}
        ne = len(vias)
        Sa = mu_U.shape[0]
        H = np.zeros((Sa, ne, len(U) * N))
        yv = np.array([v for _, _, v, _ in vias])
        Rv = np.diag([s for _, _, _, s in vias])
        for e, (t, d, _, _) in enumerate(vias):
            k = int(round(t / self.dt))
            _, psi = self._grid.rows(act, k + 1)
            p = pos[d]
            H[:, e, p * N:(p + 1) * N] = psi[:, k]
        SH = np.matmul(Sig, np.swapaxes(H, 1, 2))  # (Sa, UN, ne)
        Sv = symmetrize(np.matmul(H, SH) + Rv)
        L = chol_batched(Sv, what="via innovation covariance")
        Linv = np.linalg.inv(L)
        Kt = np.matmul(Linv, np.swapaxes(SH, 1, 2))  # L^{-1} (Sigma H^T)^T, (Sa, ne, UN)
        innov = yv[None] - np.einsum("sei,si->se", H, mu_U)
        mu_new = mu_U + np.einsum("sei,se->si", Kt, np.einsum("sef,sf->se", Linv, innov))
        Sig_new = symmetrize(Sig - np.matmul(np.swapaxes(Kt, 1, 2), Kt))
        return mu_new, Sig_new
