"""Phase posterior and moment-matched prediction (eq. 19-26), batch and online.

For each phase sample alpha_j the observed DoFs' rows give sufficient statistics per observed DoF
(A_jd = sum_k psi_jk psi_jk^T, b_jd = sum_k psi_jk y_kd over the rows where DoF d is observed);
the evidence p(D | alpha_j) (eq. 20-22) and the weight posterior (eq. 12-13) are computed in
information form on the observed DoFs' weight block o only (|o| = len(dims) * N), and the other
DoFs follow linearly from the Gaussian prior: w = mu + J (w_o - mu_o) + eps, J = Sigma_{:,o} Sigma_oo^{-1}.
`OnlinePredictor.update` adds one row to every sample's covariance-form posterior over w_o by one
rank-(observed scalars) Kalman step (cost O(S (|dims| N)^2), independent of the number of rows so
far); `ProMP.predict` builds the same statistics in one pass and runs the same posterior code.
Samples whose normalised weight is below `WEIGHT_SKIP` (1e-12) are skipped in the mixture (eq. 23-24);
the error this makes is below 1e-12 times the spread of the per-sample means.

Prediction never forms a per-sample covariance over all output weights unless `return_cov` asks
for it: via points are applied through the gain Sigma_U H^T = S_cond[U] H^T + J (C G^T), G = H J
(|via| columns), the mean is sum_j w_j Psi_j mu_j over the active samples' rows, and the variance
uses only the N x N diagonal blocks of each output DoF. Rows after every active phase reached 1
are copies of the last changing row; `steps=` evaluates only the rows asked for.
"""

from __future__ import annotations

import math

import numpy as np

from handover_sim._fast import cholesky as _cholesky
from handover_sim._fast import einsum as _einsum
from handover_sim._fast import inv as _inv
from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.promp._threads import single_blas_thread
from handover_sim.promp.gaussian import chol_batched, symmetrize
from handover_sim.promp.posterior import (  # Prediction, Conditioner, check_dims re-exported
    LOG2PI, Conditioner, PhaseGrid, Prediction, block_idx, check_dims, flat_via, parse_via_items, phase_posterior)

__all__ = ["Prediction", "OnlinePredictor", "WEIGHT_SKIP", "Conditioner", "check_dims"]

WEIGHT_SKIP = 1e-12


class _UpdateWork:
    """The work arrays of `OnlinePredictor.update` for S samples, oN observed weights in o blocks."""

    def __init__(self, S: int, oN: int, o: int):
        self.Cu = np.empty((S, oN * o, 1))
        self.BE = np.empty((S, o, oN + 1))
        self.VtT = np.empty((S, oN, o))
        self.CC = np.empty((S, oN, oN))


def _logsumexp1(a: np.ndarray) -> float:
    """log(sum(exp(a))) of a 1-D array (max-shifted; -inf if every entry is -inf)."""
    mx = float(a.max())
    if not math.isfinite(mx):
        return mx
    return mx + math.log(float(np.exp(a - mx).sum()))



class OnlinePredictor:
    """Incremental phase estimation and prediction (Sec. III-C), created by `ProMP.online`.

    Keeps, per phase sample, the Gaussian posterior over the observed DoFs' weights and
    log p(D | alpha_j); `update` costs O(S (|dims| N)^2) whatever the number of rows so far.
    `predict` equals `ProMP.predict` on the same rows and samples (to rounding, ~1e-12).
    """

    def __init__(self, model, dims: tuple, alphas: np.ndarray, dt: float, *, fixed: bool = False,
                 log_iw: np.ndarray | None = None, noise_var: np.ndarray | None = None,
                 prior_key=None, phase=None):
        self._model = model
        # the observation model of inference: per-DoF noise (D,) and the weight prior (the
        # calibrated ones of `ProMP.fit` unless the caller chose others, see `ProMP._inference`)
        self._noise = model.predict_noise_var_ if noise_var is None else noise_var
        # the calibrated factor on the predicted variance of the observed target DoFs (None: 1),
        # for the calibrated observation model only
        vs = getattr(model, "predict_var_scale_", None)
        self._vscale = vs if (noise_var is None and prior_key is None and vs is not None
                              and np.any(vs != 1.0)) else None
        self.dims = dims
        self.dt = float(dt)
        self.alphas = alphas
        self._fixed = fixed
        N = model.n_basis
        self._N = N
        self._cond = model._conditioner(dims, prior_key)
        self._noise_o = self._noise[list(dims)]
        self._all_obs = np.arange(len(dims))
        self._R_all = np.diag(self._noise_o)
        self.n_max = model._max_steps(dt)
        # the phase model of the samples: the model's own, or another one (ProMP.online_phase)
        phase = model.phase_ if phase is None else phase
        self._grid = PhaseGrid(phase, model.basis_, alphas, dt, self.n_max)
        self.durations = phase.durations(alphas, dt)
        with np.errstate(invalid="ignore"):
            self._dur_rows = np.ceil(self.durations / self.dt - 1e-9)  # rows covering each duration
        S = alphas.shape[0]
        # per-sample Gaussian posterior over the observed DoFs' weights w_o, and log p(D | alpha_j)
        self._m = np.broadcast_to(self._cond.mu_o, (S, self._cond.mu_o.shape[0])).copy()
        self._C = np.broadcast_to(self._cond.S_oo, (S,) + self._cond.S_oo.shape).copy()
        self._ll = np.zeros(S)
        # log importance weights log p(alpha_j) - log q(alpha_j) of samples drawn from a proposal q
        # instead of the prior (None: drawn from the prior, eq. 19 as in the paper)
        self._log_iw = None if log_iw is None else np.asarray(log_iw, dtype=float).copy()
        self.n_observed = 0
        self._post = None
        self._work = None  # _UpdateWork of update(), made at its first call
        self._last_change = None
        self._cache: dict = {}
        self._out_cache: dict = {}

    # -- observations -----------------------------------------------------------------------
    def _check_rows(self, Y: np.ndarray, what: str) -> None:
        if np.isinf(Y).any():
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
        full = math.isfinite(float(y.sum()))  # no NaN and no inf: the common case, one check
        if not full:
            self._check_rows(y, "observation")
        k = self.n_observed
        if k >= self.n_max:
            raise InvalidInputError(
                f"observation row {k} is past the longest duration the model allows "
                f"({self._model.max_duration_:.3f} s = {self.n_max} rows at dt {self.dt})")
        obs = self._all_obs if full else np.flatnonzero(~np.isnan(y))
        if obs.shape[0]:
            self._update_row(k, y, obs, full)
        self.n_observed = k + 1
        self._post = None

    @single_blas_thread
    def _update_row(self, k: int, y: np.ndarray, obs: np.ndarray, full: bool) -> None:
        # all observed scalars of this row at once: y_obs = H w_o + eps, H = rows psi^T on the
        # observed DoFs' blocks; exact Gaussian update of every sample's posterior (eq. 12-13,
        # covariance form) and of log p(D | alpha_j) (eq. 20-22) by the chain rule
        # p(D) = prod_k p(y_k | y_<k): a rank-|obs| update, one batched product per step. One BLAS
        # thread: on these small products threads only add their start-up (the values are those
        # of any thread count). The work arrays are allocated once per predictor.
        g = self._grid
        kk = min(k, g.n_store - 1)
        psi = (g._Psi if kk < g._done else g.psi(kk + 1))[:, kk]  # (S, N)
        N = self._N
        C, m = self._C, self._m
        S, oN = m.shape
        o = oN // N
        no = obs.shape[0]
        wk = self._work
        if wk is None:
            wk = self._work = _UpdateWork(S, oN, o)
        psi_c = psi[:, :, None]
        # Cu[s, a, i] = (C_s h_i)_a with h_i = psi_s on block i
        Cu = np.matmul(C.reshape(S, oN * o, N), psi_c, out=wk.Cu).reshape(S, oN, o)
        # BE[s, j] = [C_s h_j, e_sj] for the observed j: gains and innovations, whitened together
        BE = wk.BE if no == o else np.empty((S, no, oN + 1))
        BE[:, :, :oN] = np.swapaxes(Cu if no == o else Cu[:, :, obs], 1, 2)
        Hm = _einsum("sin,sn->si", m.reshape(S, o, N), psi)
        BE[:, :, oN] = y - Hm if no == o else y[obs] - Hm[:, obs]
        # innovation covariance H C H^T + R (S, no, no)
        Sv = np.matmul(BE[:, :, :oN].reshape(S, no * o, N), psi_c).reshape(S, no, o)
        if no < o:
            Sv = Sv[:, :, obs]
        Sv += self._R_all if no == o else np.diag(self._noise_o[obs])
        try:
            L = _cholesky(Sv)
        except np.linalg.LinAlgError:
            L = chol_batched(symmetrize(Sv), what="innovation covariance of an observation")
        X = np.matmul(_inv(L), BE)  # L^-1 [C H^T, e]^T... rows: whitened gains, innovations
        Vt, z = X[:, :, :oN], X[:, :, oN]
        # log N(e; 0, L L^T) = -(n/2) log 2 pi - sum log diag L - |L^-1 e|^2 / 2
        self._ll -= np.log(L.reshape(S, no * no)[:, ::no + 1]).sum(axis=1) + 0.5 * (z * z).sum(axis=1) \
            + 0.5 * no * LOG2PI
        m += _einsum("si,sia->sa", z, Vt)
        VtT = wk.VtT if no == o else np.empty((S, oN, no))
        np.copyto(VtT, np.swapaxes(Vt, 1, 2))
        np.matmul(VtT, Vt, out=wk.CC)
        C -= wk.CC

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
        _, Psi = self._grid.rows(slice(None), m)  # (S, m, N)
        S, o, N = Psi.shape[0], Y.shape[1], self._N
        A = np.empty((S, o, N, N))
        cache = {}
        for i in range(o):
            key = mask[:, i].tobytes()
            if key not in cache:
                Pm = Psi if mask[:, i].all() else Psi[:, mask[:, i]]  # all rows observed: no copy
                cache[key] = np.matmul(np.swapaxes(Pm, 1, 2), Pm)
            A[:, i] = cache[key]
        b = np.einsum("smn,mi->sin", Psi, Y0)
        c = np.sum(Y0 * Y0, axis=0)
        n = mask.sum(axis=0).astype(float)
        ll, m_post, Linv = phase_posterior(self._cond, A, b, c, n, self._noise_o)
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
            # eq. (19): samples from the prior are weighted by their likelihood alone (footnote 4);
            # samples from a proposal q also by p(alpha_j) / q(alpha_j) (importance sampling), and
            # the evidence p(D) = E_q[p(D | alpha) p(alpha) / q(alpha)] is estimated the same way
            a = ll if self._log_iw is None else ll + self._log_iw
            lse = _logsumexp1(a)
            logw = np.zeros(1) if self._fixed else a - lse
            log_ev = float(lse - np.log(S))
            self._post = (ll, logw, log_ev)
        return self._post

    @property
    def phase_samples(self) -> np.ndarray:
        """The phase samples alpha_j, shape (S, P)."""
        return self.alphas.copy()

    @property
    def weights(self) -> np.ndarray:
        """Posterior weights of the phase samples given the rows so far (eq. 19), shape (S,)."""
        return np.exp(self._posterior()[1]) * np.ones(self.alphas.shape[0])

    @property
    def log_evidence(self) -> float:
        """Log evidence of the rows so far, log mean_j p(D | alpha_j) (eq. 20; with a proposal the
        importance-weighted mean); 0 with no row."""
        return float(self._posterior()[2])

    def _t_eff(self, act: np.ndarray, T: int) -> int:
        """Rows 0..T_eff-1 hold every change of z among samples `act` in rows 0..T-1; later rows
        equal row T_eff - 1 (all active phases held at 1)."""
        if self._last_change is None:
            Z = self._grid.Z
            if Z.shape[1] < 2:
                self._last_change = np.full((Z.shape[0], 1), -1)
            else:
                ch = Z[:, 1:] != Z[:, :-1]
                idx = np.where(ch, np.arange(ch.shape[1])[None, :], -1)
                self._last_change = np.maximum.accumulate(idx, axis=1)  # last change at or before k
        lc = self._last_change
        if T < 2:
            return 1
        c = int(np.max(lc[act, min(T - 2, lc.shape[1] - 1)]))
        return c + 2 if c >= 0 else 1

    def _blocks(self, key: tuple, make):
        v = self._cache.get(key)
        if v is None:
            v = self._cache[key] = make()
        return v

    def predict(self, *, horizon: int | None = None, via=None, out_dims=None,
                return_cov: bool = False, return_var: bool = True, steps=None) -> Prediction:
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
        steps : array_like of int, optional
            Row indices (in [0, T)) at which to evaluate mean / var / cov; the other rows are NaN
            (shapes, t, z_mean and the weights are unchanged). The values at these rows equal the
            full prediction's up to rounding; the cost no longer grows with T. Default: all rows.
        """
        if return_var or return_cov:  # rows x samples x DoFs products: one BLAS thread
            return self._predict_1t(horizon, via, out_dims, return_cov, return_var, steps)
        # the mean alone is a few tiny products, cheaper than switching the thread count
        return self._predict(horizon, via, out_dims, return_cov, return_var, steps)

    @single_blas_thread
    def _predict_1t(self, *args):
        return self._predict(*args)

    def _predict(self, horizon, via, out_dims, return_cov, return_var, steps) -> Prediction:
        model = self._model
        D = model.n_dofs
        out, cols = self._out_dims(out_dims, D)
        vias = parse_via_items(via, D)
        ll, logw, log_ev = self._posterior()
        w_all = np.exp(logw)
        act = np.flatnonzero(w_all >= WEIGHT_SKIP)
        w = w_all[act]
        w = w / w.sum()
        durs = self.durations
        if horizon is None:
            T = int(self._dur_rows[act].max()) + 1
            T = max(min(T, self.n_max), self.n_observed, 1)
        else:
            if not isinstance(horizon, (int, np.integer)) or horizon < 1:
                raise InvalidInputError(f"horizon must be an int >= 1 rows, got {horizon!r}")
            T = int(horizon)
        if steps is None:
            rows = None
        elif type(steps) in (list, tuple) and steps and all(type(k) is int and 0 <= k < T for k in steps):
            rows = np.array(sorted(set(steps)))  # the policy's call: a few int rows; same as below
        else:
            try:
                st = np.asarray(steps)
                ok = st.ndim <= 1 and st.size > 0 and np.all(st == np.round(st))
            except (TypeError, ValueError):
                ok = False
            if not ok or np.any(st < 0) or np.any(st >= T):
                raise InvalidInputError(f"steps must be a non-empty list of int rows in [0, {T}), got {steps!r}")
            rows = np.unique(np.atleast_1d(st).astype(int))
        # rows after every active sample's phase stopped changing (held at 1) are all equal to the
        # last changing row: compute T_eff rows and repeat the last one (exact, saves the tail)
        T_eff = self._t_eff(act, T)
        rep = np.minimum(np.arange(T), T_eff - 1) if return_cov else None
        src_rows = None if rows is None else np.minimum(rows, T_eff - 1)  # = rep[rows]
        nz = min(T, self.n_max)
        z_mean = w @ self._grid.Z[act, :nz]
        if T > nz:
            z_mean = np.concatenate([z_mean, np.full(T - nz, z_mean[-1])])
        if return_cov:
            mean, var, C = self._moments_cov(flat_via(vias), out, act, w, T_eff)
        else:
            mean, var = self._moments(vias, out, act, w, T_eff, src_rows, return_var)
            C = None
        # computed rows -> output rows (rows past T_eff repeat row T_eff - 1)
        oi = list(out)
        mean_full = np.empty((T, D))
        mean_full.fill(np.nan)
        var_full = np.empty((T, D))
        var_full.fill(np.nan)
        cov_full = None
        if rows is None:
            mean_full[:T_eff, cols] = mean
            mean_full[T_eff:, cols] = mean[-1]
            if return_var or return_cov:
                v = np.maximum(var, 0.0)
                var_full[:T_eff, cols] = v
                var_full[T_eff:, cols] = v[-1]
            if return_cov:
                cov_full = np.full((T, D, D), np.nan)
                cov_full[np.ix_(np.arange(T), oi, oi)] = C[rep]
        else:
            src = rep[rows] if return_cov else slice(None)
            rc = (rows, cols) if isinstance(cols, slice) else np.ix_(rows, oi)  # same entries
            mean_full[rc] = mean[src]
            if return_var or return_cov:
                var_full[rc] = np.maximum(var[src], 0.0)
            if return_cov:
                cov_full = np.full((T, D, D), np.nan)
                cov_full[np.ix_(rows, oi, oi)] = C[src]
        return Prediction(
            t=np.arange(T) * self.dt, dt=self.dt, mean=mean_full, var=var_full, cov=cov_full,
            duration=float(w @ durs[act]), durations=durs.copy(),
            phase_samples=self.alphas.copy(), weights=w_all, log_weights=logw.copy(),
            log_evidence=log_ev, alpha_mean=w @ self.alphas[act], z_mean=z_mean,
            n_observed=int(self.n_observed))

    def _out_dims(self, out_dims, D: int):
        """(``check_dims(out_dims)``, the output columns: a slice if they are consecutive, else the
        list), remembered per list of DoFs (the policy asks for the same ones at every step)."""
        key = tuple(out_dims) if type(out_dims) in (list, tuple) else None
        try:
            v = self._out_cache.get(key) if key is not None else None
        except TypeError:  # unhashable entries: check_dims says what is wrong
            key = v = None
        if v is None:
            out = check_dims(out_dims, D, "out_dims")
            oi = list(out)
            v = (out, slice(oi[0], oi[-1] + 1) if oi == list(range(oi[0], oi[-1] + 1)) else oi)
            if key is not None:
                self._out_cache[key] = v
        return v

    # -- per-sample weight posteriors over the output (and via) DoFs --------------------------
    def _cond_U(self, U: tuple):
        """mu_w and J rows of the DoFs U (cached per U)."""
        def make():
            Ui = block_idx(U, self._N)
            return Ui, self._cond.mu[Ui], np.ascontiguousarray(self._cond.J[Ui].T)  # (oN, UN)
        return self._blocks(("U", U), make)

    def _via_terms(self, vias, U: tuple, act):
        """H rows of the via observations for samples `act`, and their products with the prior.

        Returns psi1 (Sa, N) if every entry is on one row (else None), psi_e (Sa, ne, N) (None if
        psi1 is given and pos is None),
        pos (ne,) block of each entry in U (None when pos == 0..ne-1), G = H J (Sa, ne, oN),
        SH = H S_cond[:, U] (Sa, ne, UN), yv (ne,), Rv (ne, ne).
        """
        N = self._N
        D = self._model.n_dofs
        cond = self._cond
        de = vias[0][1] if len(vias) == 1 else sum((dv for _, dv, _, _ in vias), ())
        kr = [min(int(round(t / self.dt)), self.n_max - 1) for t, _, _, _ in vias]  # row per item
        oN = cond.mu_o.shape[0]
        Ui = self._cond_U(U)[0]

        def make():
            Jv = cond.J.reshape(D, N, oN)[list(de)]  # (ne, N, oN)
            Scv = cond.S_cond.reshape(D, N, D * N)[list(de)][:, :, Ui]  # (ne, N, UN)
            pos = [U.index(d) for d in de]
            JS_f = np.concatenate([Jv.transpose(1, 0, 2).reshape(N, -1),
                                   Scv.transpose(1, 0, 2).reshape(N, -1)], axis=1)  # (N, ne (oN + UN))
            return Jv, Scv, JS_f, None if pos == list(range(len(de))) else np.array(pos)
        Jv, Scv, JS_f, pos = self._blocks(("via", de, U), make)
        if len(vias) == 1:
            yv, Rv = vias[0][2], np.diag(vias[0][3])
        else:
            yv = np.concatenate([v for _, _, v, _ in vias])
            Rv = np.diag(np.concatenate([r for _, _, _, r in vias]))
        Sa = act.shape[0]
        ne = len(de)
        if all(k == kr[0] for k in kr):  # one row for every entry: one plain matrix product
            psi1 = self._grid.psi_rows(act, kr[0])  # (Sa, N)
            psi_e = None if pos is None else np.broadcast_to(psi1[:, None, :], (Sa, ne, N))
            GS = psi1 @ JS_f
            G = GS[:, :ne * oN].reshape(Sa, ne, oN)
            SH = GS[:, ne * oN:].reshape(Sa, ne, Ui.shape[0])
        else:
            psi1 = None
            kv = np.repeat(kr, [len(dv) for _, dv, _, _ in vias])  # row per entry
            psi_e = self._grid.psi_rows(act[:, None], kv[None, :])  # (Sa, ne, N)
            G = np.einsum("sen,eno->seo", psi_e, Jv)
            SH = np.einsum("sen,enu->seu", psi_e, Scv)
        return psi1, psi_e, pos, G, SH, yv, Rv

    def _posterior_U(self, vias, out: tuple, act, need_cov: bool):
        """Per active sample, mean (Sa, no, N) of the output DoFs' weights given the observations
        (eq. 12-13 on w_o, then w = mu + J (w_o - mu_o) + eps) and the via points (Kalman update);
        with need_cov also their diagonal blocks (Sa, no, N, N) of the covariance."""
        N = self._N
        cond = self._cond
        U = tuple(out) + tuple(sorted({d for _, dv, _, _ in vias for d in dv} - set(out)))
        Ui, mu_Ui, JUt = self._cond_U(U)
        nu, no, Sa = len(U), len(out), act.shape[0]
        S = self._m.shape[0]
        m_act = self._m if Sa == S else self._m[act]
        dm = m_act - cond.mu_o  # (Sa, oN)
        mu_U = dm @ JUt
        mu_U += mu_Ui  # (Sa, UN)
        Cact = None
        if need_cov or vias:
            Cact = self._C if Sa == S else self._C[act]
        if vias:
            psi1, psi_e, pos, G, SH, yv, Rv = self._via_terms(vias, U, act)
            ne = G.shape[1]
            CG = np.matmul(Cact, np.swapaxes(G, 1, 2))  # C H'^T with H' = H J, (Sa, oN, ne)
            # innovation covariance H Sigma_U H^T + R = H S_cond H^T + G C G^T + R, innovation
            SH4 = SH.reshape(Sa, ne, nu, N)
            mu4 = mu_U.reshape(Sa, nu, N)
            if psi1 is not None and pos is None:
                HSH = np.einsum("sefn,sn->sef", SH4[:, :, :ne], psi1)
                Hmu = np.einsum("sen,sn->se", mu4[:, :ne], psi1)
            else:
                p_ = np.arange(ne) if pos is None else pos
                HSH = np.einsum("sefn,sfn->sef", SH4[:, :, p_], psi_e)
                Hmu = np.einsum("sen,sen->se", mu4[:, p_], psi_e)
            Sv = np.matmul(G, CG)
            Sv += HSH
            Sv += Rv  # symmetric up to rounding; cholesky reads its lower triangle
            innov = yv - Hmu
            # a = Sv^-1 innov by one batched solve (the same in the mean-only and variance paths,
            # so that their means agree bit for bit); if Sv is singular, or (variance path) not
            # PD, the jittered factorisation is used instead
            try:
                if need_cov:
                    L = np.linalg.cholesky(Sv)
                a = np.linalg.solve(Sv, innov[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                L = chol_batched(Sv, what="via innovation covariance")
                Sv = np.matmul(L, np.swapaxes(L, 1, 2))
                a = np.linalg.solve(Sv, innov[:, :, None])[:, :, 0]
            Linv = np.linalg.inv(L) if need_cov else None
            # mu + Sigma H^T a, Sigma H^T = S_cond[U] H^T + J C G^T
            mu_U += np.einsum("soe,se->so", CG, a) @ JUt
            mu_U += np.einsum("seu,se->su", SH, a)
        mu_out = mu_U.reshape(Sa, nu, N)[:, :no]
        if not need_cov:
            return mu_out, None
        # diagonal blocks of Sigma_U = S_cond + J C J^T (- the via's B Sv^-1 B^T)
        Jo = JUt[:, :no * N]  # (oN, noN)
        JC = np.matmul(Jo.T, Cact)  # (Sa, noN, oN)
        Jb = np.ascontiguousarray(Jo.T.reshape(no, N, -1).transpose(0, 2, 1))  # (no, oN, N)
        blocks = np.matmul(JC.reshape(Sa, no, N, -1), Jb[None])  # (Sa, no, N, N)
        blocks += cond.S_cond_blocks[list(out)][None]
        if vias:
            B = np.swapaxes(SH[:, :, :no * N], 1, 2) + np.matmul(Jo.T, CG)  # Sigma H^T, (Sa, noN, ne)
            K = np.matmul(B, np.swapaxes(Linv, 1, 2)).reshape(Sa, no, N, ne)
            blocks -= np.matmul(K, np.swapaxes(K, 2, 3))
        return mu_out, symmetrize(blocks)

    def _moments(self, vias, out, act, w, T_eff, rows, return_var):
        """Mixture mean (R, no) and variance (R, no) (eq. 23-26, diagonal) at rows 0..T_eff-1
        (or the given rows), without forming per-row covariances across DoFs."""
        mu_out, blocks = self._posterior_U(vias, out, act, return_var)
        Sa, no, N = mu_out.shape
        if rows is not None:
            P = self._grid.psi_rows(act[:, None], rows[None, :])  # (Sa, R, N)
        else:
            Psi = self._grid.psi(T_eff)
        Y = np.ascontiguousarray((w[:, None, None] * mu_out).transpose(0, 2, 1))  # (Sa, N, no)
        if rows is not None:
            mean = _einsum("srn,snd->rd", P, Y)  # eq. (23) with (25)
        else:  # one product per active sample (as fast as one gathered product here)
            mean = Psi[act[0], :T_eff] @ Y[0]
            for i in range(1, Sa):
                mean += Psi[act[i], :T_eff] @ Y[i]
        if not return_var:
            return mean, None  # (the caller reads no variance)
        noise_out = self._noise[list(out)]
        if rows is None:
            P = Psi[act, :T_eff]  # (Sa, T_eff, N)
        means = np.matmul(P, np.swapaxes(mu_out, 1, 2))  # eq. (25), (Sa, R, no)
        dev = means - mean[None]
        R = P.shape[1]
        # psi^T Sigma_dd psi for every row and DoF: one batched product, then a row-wise dot
        Q = np.matmul(P, blocks.transpose(0, 2, 1, 3).reshape(Sa, N, no * N)).reshape(Sa, R, no, N)
        vars_ = np.maximum(np.einsum("srpn,srn->srp", Q, P), 0.0)  # eq. (26) without the noise
        var = np.einsum("s,srd->rd", w, vars_ + dev * dev) + noise_out  # eq. (24) diagonal
        if self._vscale is not None:
            var *= self._vscale[list(out)]
        return mean, var

    def _moments_cov(self, vias, out, act, w, T_eff):
        """Mean, variance and per-row covariance across the output DoFs (rows 0..T_eff-1)."""
        N = self._N
        cond = self._cond
        _, Psi = self._grid.rows(act, T_eff)
        U = list(out) + sorted({d for _, d, _, _ in vias} - set(out))
        Ui = block_idx(U, N)
        dm = self._m[act] - cond.mu_o  # (Sa, oN)
        mu_U = cond.mu[Ui] + dm @ cond.J[Ui].T  # w = mu + J (w_o - mu_o), (Sa, UN)
        nu = len(U)
        no = len(out)
        JC = np.matmul(cond.J[Ui], self._C[act])  # J C, (Sa, UN, oN)
        Sig = symmetrize(cond.S_cond[np.ix_(Ui, Ui)] + np.matmul(JC, cond.J[Ui].T))  # (Sa, UN, UN)
        if vias:
            mu_U, Sig = self._apply_via(vias, U, act, mu_U, Sig)
        Sig4 = Sig.reshape(-1, nu, N, nu, N)
        blocks = np.stack([Sig4[:, p, :, p, :] for p in range(no)], axis=1)
        mu_out = mu_U.reshape(-1, nu, N)[:, :no]  # (Sa, no, N)
        means = np.matmul(Psi, np.swapaxes(mu_out, 1, 2))  # eq. (25), (Sa, T, no)
        mean = np.einsum("s,std->td", w, means)  # eq. (23)
        dev = means - mean[None]
        noise_out = self._noise[list(out)]
        Y = np.matmul(Psi[:, None], blocks)  # (Sa, no, T, N)
        vars_ = np.maximum(np.einsum("sptn,stn->stp", Y, Psi), 0.0)  # eq. (26) without the noise
        var = np.einsum("s,std->td", w, vars_ + dev * dev) + noise_out  # eq. (24) diagonal
        Sig_oo = Sig4[:, :no, :, :no, :]  # (Sa, no, N, no, N)
        C = np.einsum("stn,sdnem,stm->stde", Psi, Sig_oo, Psi)
        C = np.einsum("s,stde->tde", w, C + dev[:, :, :, None] * dev[:, :, None, :])
        C = symmetrize(C) + np.diag(noise_out)[None]
        if self._vscale is not None:
            sc = self._vscale[list(out)]
            var *= sc
            C *= np.sqrt(np.outer(sc, sc))[None]
        return mean, var, C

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
