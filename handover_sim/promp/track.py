"""Online phase tracking that allows speed changes and stops (beyond the paper's Sec. III-C).

The paper estimates the phase online by weighting S fixed phase parameters alpha_j drawn from
p(alpha) with p(D | alpha_j) (eq. 19-22): every sample keeps its speed profile for the whole
movement, so a person who pauses or changes speed half-way is matched by no sample. `PhaseTracker`
is a Rao-Blackwellised particle filter over the phase instead:

- particle state: phase z, movement clock tau (advances only while moving), a moving / stopped
  mode, and phase parameters alpha (zdot = alpha for `LinearPhase`, zdot = phi(tau)^T alpha for
  `MultiPhase`, eq. 11), drawn at the start from the learned N(mu_alpha, Sigma_alpha);
- motion model per step dt: a moving particle stops with probability 1 - exp(-stop_rate dt), a
  stopped one resumes with probability 1 - exp(-resume_rate dt); z <- min(z + dt zdot, 1) with
  zdot = max(phi(tau)^T alpha, 0) while moving and 0 while stopped (z never runs backwards);
  tau <- tau + dt while moving; alpha <- alpha exp(q sqrt(dt) eps), eps ~ N(0, 1) (a random walk
  of the log speed: the person accelerates or slows down; q = `process_noise`, 1/sqrt(s));
- observation model: the ProMP. Each particle carries the exact Gaussian posterior
  p(w_o | y_1:k, z_1:k) of the observed DoFs' weights given its own phase history, updated per row
  by a Kalman step (eq. 12-13 in covariance form); the particle's weight is multiplied by the
  row's predictive density N(y_k; Psi(z_k) m, Psi C Psi^T + R) (eq. 20-22 by the chain rule);
- systematic resampling when the effective sample size falls below ``resample_below * S``;
- prediction: the moment-matched mixture over particles (eq. 23-26), each particle extrapolated in
  its current mode with its own alpha, and the unobserved DoFs following from the Gaussian prior
  by w = mu + J (w_o - mu_o) + eps (as in `infer`).

With ``process_noise=0``, ``stop_rate=0`` and ``resample_below=0`` the tracker is the paper's
online estimation: its particle weights and predictions equal `OnlinePredictor`'s for the same
phase samples (tests compare them).

A row that makes every particle's log-likelihood non-finite (degenerate weights), or, with the
optional gate, lies outside the chi-square gate for every particle, is reported as an outlier and
not absorbed: weights and posteriors stay as they were, outputs stay finite.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from handover_sim.errors import (
    InvalidInputError, NotFittedError, PhaseModelError, ShapeError)
from handover_sim.promp.gaussian import (
    as_rng, chol, chol_batched, inv_from_chol, mvn_logpdf, sample_mvn, symmetrize)
from handover_sim.promp.phase import LinearPhase, MultiPhase

__all__ = ["PhaseTracker", "TrackState", "TrackPrediction", "check_rate"]

LOG2PI = float(np.log(2.0 * np.pi))


class TrackState(NamedTuple):
    """The tracker's estimate after a row (weighted over particles).

    z_mean, z_sd : phase estimate and its standard deviation
    zdot_mean, zdot_sd : phase velocity (1/s) estimate and its standard deviation
    p_stopped : posterior probability that the movement is stopped
    alpha_mean : (P,) posterior mean of the phase parameters
    ess : effective sample size of the particle weights before any resampling of this row
    log_evidence : log p(y_1:k), the running estimate (outlier rows excluded)
    log_lik_row : log p(y_k | y_1:k-1) (NaN for an outlier row)
    outlier : the row was outside the gate for every particle and was not absorbed
    resampled : the particles were resampled after this row
    n_rows : rows seen so far
    """

    z_mean: float
    z_sd: float
    zdot_mean: float
    zdot_sd: float
    p_stopped: float
    alpha_mean: np.ndarray
    ess: float
    log_evidence: float
    log_lik_row: float
    outlier: bool
    resampled: bool
    n_rows: int


class TrackPrediction(NamedTuple):
    """Moment-matched prediction over particles (eq. 23-26).

    steps : (H,) row offsets from the current row (0 = now)
    t : (H,) their times from now (s)
    z_mean, z_var : (H,) phase mean and variance
    mean, var : (H, D) predictive mean and variance (observation noise included, eq. 26); NaN for
        DoFs not asked for
    """

    steps: np.ndarray
    t: np.ndarray
    z_mean: np.ndarray
    z_var: np.ndarray
    mean: np.ndarray
    var: np.ndarray


def check_rate(name: str, v) -> float:
    """``v`` as a float, which must be finite and >= 0 (a rate, a noise level, a probability floor)."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise InvalidInputError(f"{name} must be a finite float >= 0, got {v!r}") from None
    if not math.isfinite(v) or v < 0:
        raise InvalidInputError(f"{name} must be a finite float >= 0, got {v!r}")
    return v


class PhaseTracker:
    """Particle filter over the phase with the ProMP as observation model (see the module text).

    Parameters
    ----------
    model : ProMP, fitted, with a LinearPhase or MultiPhase phase
    dims : sequence of int, the observed DoFs (default: all), in the order of `update`'s rows
    n_particles : int >= 2, number S of particles (cost per row O(S (len(dims) N)^2))
    process_noise : float >= 0, q: std of the log-speed random walk per sqrt(s) (0.3: the speed
        drifts by about 30 % in one second)
    stop_rate : float >= 0, hazard (1/s) that a moving person stops (1.0: a stop shows within a
        few rows among 64 particles; false stops die out as soon as the person moves on)
    resume_rate : float >= 0, hazard (1/s) that a stopped person resumes (1.0: pauses of ~1 s)
    resample_below : float in [0, 1], resample when ESS < resample_below * S (0: never)
    gate_prob : float in [0, 1), optional gate: a row is also an outlier when, for every
        particle, its whitened squared innovation exceeds the chi-square quantile of upper tail
        gate_prob. Default 0 (no gate): a motion the particles do not yet follow (the first rows
        of a pause) makes large innovations for every particle, and those rows are what moves
        the weight to the particles that stopped; gate only against known sensor glitches.
    rng : int seed or numpy Generator (phase samples, motion noise, resampling)
    """

    def __init__(self, model, *, dims=None, n_particles: int = 64, process_noise: float = 0.3,
                 stop_rate: float = 1.0, resume_rate: float = 1.0, resample_below: float = 0.5,
                 gate_prob: float = 0.0, rng=None):
        if not getattr(model, "is_fitted", False):
            raise NotFittedError("PhaseTracker needs a fitted ProMP; call fit(demos, dt) or ProMP.load(path)")
        phase = model.phase_
        if not isinstance(phase, (LinearPhase, MultiPhase)):
            raise PhaseModelError(f"phase must be a LinearPhase or MultiPhase, got {type(phase).__name__}")
        if not isinstance(n_particles, (int, np.integer)) or isinstance(n_particles, bool) or n_particles < 2:
            raise InvalidInputError(f"n_particles must be an int >= 2, got {n_particles!r}")
        self.process_noise = check_rate("process_noise", process_noise)
        self.stop_rate = check_rate("stop_rate", stop_rate)
        self.resume_rate = check_rate("resume_rate", resume_rate)
        rb = check_rate("resample_below", resample_below)
        if rb > 1:
            raise InvalidInputError(f"resample_below must lie in [0, 1], got {resample_below!r}")
        gp = check_rate("gate_prob", gate_prob)
        if gp >= 1:
            raise InvalidInputError(f"gate_prob must lie in [0, 1), got {gate_prob!r}")
        mu_a, S_a = np.asarray(model.mu_alpha_, float), np.asarray(model.Sigma_alpha_, float)
        if not (np.all(np.isfinite(mu_a)) and np.all(np.isfinite(S_a))):
            raise PhaseModelError(f"the phase model cannot be integrated: non-finite phase parameters "
                                  f"(mu_alpha {mu_a}, Sigma_alpha {S_a.tolist()})")
        D, N = model.n_dofs, model.n_basis
        if dims is None:
            dims = tuple(range(D))
        try:
            dims = tuple(int(d) for d in dims)
        except (TypeError, ValueError):
            raise InvalidInputError(f"dims must be a sequence of DoF indices in [0, {D}), got {dims!r}") from None
        if not dims or any(d < 0 or d >= D for d in dims) or len(set(dims)) != len(dims):
            raise InvalidInputError(f"dims must be distinct DoF indices in [0, {D}), got {list(dims)}")
        self.model = model
        self.dims = dims
        self.n_particles = int(n_particles)
        self.resample_below = rb
        self.gate_prob = gp
        self._rng_arg = rng
        self._N = N
        self._phase = phase
        self._basis = model.basis_
        # the prior restricted to the observed block o and the map to all weights (as in infer)
        oi = np.concatenate([d * N + np.arange(N) for d in dims])
        # the observation model of inference, as predict / online use it (calibrated by
        # `ProMP.fit`, else the EM's values)
        mu, Sigma = model.mu_w_predict_, model.Sigma_w_predict_
        self._noise = np.asarray(model.predict_noise_var_, float)
        self._vscale = np.asarray(getattr(model, "predict_var_scale_", np.ones(D)), float)  # band factor
        self._mu = mu
        self._mu_o = mu[oi]
        self._S_oo = Sigma[np.ix_(oi, oi)]
        Lam = inv_from_chol(chol(self._S_oo, what="observed block of Sigma_w"))
        self._J = Sigma[:, oi] @ Lam  # (D N, oN)
        S_cond = symmetrize(Sigma - self._J @ Sigma[oi, :])
        self._S_cond_blocks = np.stack([S_cond[d * N:(d + 1) * N, d * N:(d + 1) * N] for d in range(D)])
        self._noise_o = self._noise[list(dims)]
        self._gates: dict = {}
        self._buf = None
        self.reset()

    # ------------------------------------------------------------------------------------------
    def reset(self, rng=None, *, proposal=None) -> None:
        """Start a new movement: fresh particles at z = 0.

        Parameters
        ----------
        rng : int seed or Generator, optional; default the constructor's `rng`: an int seed is
            re-seeded (reset() then replays the same particles and motion noise), a Generator
            goes on from its state, None draws fresh entropy
        proposal : (mean (P,), cov (P, P)), optional
            Draw the particles' alpha from this Gaussian instead of the prior (for example
            ``ProMP.proposal_from`` of a prediction on the rows seen so far, which are then fed
            again): each particle starts with the importance weight p(alpha) / q(alpha), so the
            filter's posterior and its evidence estimate stay those of the prior (eq. 19-22 with
            importance sampling). A movement faster or slower than any learned one, which no
            prior sample follows, is then tracked from its first rows.
        """
        self._rng = as_rng(self._rng_arg if rng is None else rng)
        S = self.n_particles
        m = self.model
        log_iw = None
        if proposal is None:
            # the phase samples exactly as ProMP.online draws them from the prior
            a = sample_mvn(m.mu_alpha_, m.Sigma_alpha_, S, self._rng)
        else:
            pm, pC = self._check_proposal(proposal)
            a = sample_mvn(pm, pC, S, self._rng)
        a = self._phase.clip_samples(a, m.max_duration_)
        if not np.all(np.isfinite(a)):
            raise PhaseModelError("the phase model cannot be integrated: non-finite sampled alpha")
        if proposal is not None:
            # importance weights at the (rarely) clipped values
            log_iw = mvn_logpdf(a, m.mu_alpha_, m.Sigma_alpha_) - mvn_logpdf(a, pm, pC)
        self._alpha = a  # (S, P)
        self._z = np.zeros(S)
        self._tau = np.zeros(S)
        self._moving = np.ones(S, dtype=bool)
        if log_iw is None:
            self._logw = np.full(S, -math.log(S))
            self._log_ev = 0.0
        else:
            lse = float(np.logaddexp.reduce(log_iw))
            self._logw = log_iw - lse
            self._log_ev = lse - math.log(S)  # log of the mean importance weight
        self._m = np.broadcast_to(self._mu_o, (S, self._mu_o.shape[0])).copy()
        self._C = np.broadcast_to(self._S_oo, (S,) + self._S_oo.shape).copy()
        self.n_rows = 0
        self._state = None

    def _check_proposal(self, proposal):
        P = self.model.mu_alpha_.shape[0]
        try:
            pm, pC = proposal
            pm = np.atleast_1d(np.asarray(pm, dtype=float))
            pC = np.atleast_2d(np.asarray(pC, dtype=float))
        except (TypeError, ValueError):
            raise InvalidInputError(f"proposal must be (mean (P,), cov (P, P)), got {proposal!r}") from None
        if pm.shape != (P,) or pC.shape != (P, P):
            raise ShapeError(f"proposal must be (mean ({P},), cov ({P}, {P})), got shapes {pm.shape}, {pC.shape}")
        if not (np.all(np.isfinite(pm)) and np.all(np.isfinite(pC))) or np.any(
                np.linalg.eigvalsh(symmetrize(pC)) <= 0):
            raise PhaseModelError(f"the phase model cannot be integrated: the proposal needs a finite mean and a "
                                  f"positive definite covariance, got {pm}, {pC.tolist()}")
        return pm, symmetrize(pC)

    # ------------------------------------------------------------------------------------------
    def _zdot(self, tau: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """Phase velocity of moving particles, >= 0: alpha (linear) or phi(tau)^T alpha (eq. 11)."""
        if isinstance(self._phase, LinearPhase):
            v = alpha[..., 0]
        else:
            v = np.einsum("...p,...p->...", self._phase.phi(tau), alpha)
        return np.maximum(v, 0.0)

    def _propagate(self, dt: float) -> None:
        S = self.n_particles
        u = self._rng.random(S)  # the same draws whatever the settings: same seed, same result
        eps = self._rng.standard_normal(S)
        p_stop = -math.expm1(-self.stop_rate * dt)
        p_go = -math.expm1(-self.resume_rate * dt)
        self._moving = np.where(self._moving, u >= p_stop, u < p_go)
        zdot = np.where(self._moving, self._zdot(self._tau, self._alpha), 0.0)
        self._z = np.minimum(self._z + dt * zdot, 1.0)  # Euler step of eq. (11); held at 1
        self._tau = self._tau + dt * self._moving
        if self.process_noise > 0:
            self._alpha = self._alpha * np.exp(self.process_noise * math.sqrt(dt) * eps)[:, None]

    def _gate(self, n: int) -> float:
        if n not in self._gates:
            if self.gate_prob == 0:
                self._gates[n] = math.inf
            else:
                import scipy.stats  # imported on first use: it costs ~0.4 s per process

                self._gates[n] = float(scipy.stats.chi2.isf(self.gate_prob, n))
        return self._gates[n]

    def update(self, y_row, dt: float | None = None) -> TrackState:
        """Take in one observation row.

        Parameters
        ----------
        y_row : array_like, shape (len(dims),), the observed DoFs now; NaN entries are unobserved
        dt : float, time (s) since the previous row (ignored for the first row; default the
            model's dt)

        Returns
        -------
        TrackState
        """
        y = np.asarray(y_row, dtype=float)
        if y.shape != (len(self.dims),):
            raise ShapeError(f"update expects shape ({len(self.dims)},) for dims {list(self.dims)}, got {y.shape}")
        if np.isinf(y).any():
            raise InvalidInputError("observation must be finite or NaN (unobserved); got inf")
        dt = self.model.dt_ if dt is None else dt
        try:
            dt = float(dt)
        except (TypeError, ValueError):
            raise InvalidInputError(f"dt must be a float > 0 (s), got {dt!r}") from None
        if not math.isfinite(dt) or dt <= 0:
            raise InvalidInputError(f"dt must be a finite float > 0 (s), got {dt!r}")
        if self.n_rows > 0:
            self._propagate(dt)
        obs = np.flatnonzero(~np.isnan(y))
        ess = self._ess()
        outlier, resampled, ll_row = False, False, 0.0
        if obs.size:
            ll, dm, dC, d2 = self._kalman(y, obs)
            finite = np.isfinite(ll)
            if not finite.any() or np.all(d2[finite] > self._gate(obs.size)):
                outlier, ll_row = True, math.nan
            else:
                ll = np.where(finite, ll, -np.inf)
                a = self._logw + ll
                lse = float(np.logaddexp.reduce(a))
                ll_row = lse  # log sum_s w_s p(y_k | s): logw sums to 1
                self._logw = a - lse
                self._log_ev += ll_row
                if finite.all():  # the common case: in place, no copies of the (S, oN, oN) stack
                    self._m += dm
                    self._C -= dC
                else:
                    self._m[finite] += dm[finite]
                    self._C[finite] -= dC[finite]
                ess = self._ess()
                if ess < self.resample_below * self.n_particles:
                    self._resample()
                    resampled = True
        self.n_rows += 1
        self._state = self._summary(ess, ll_row, outlier, resampled)
        return self._state

    def _kalman(self, y: np.ndarray, obs: np.ndarray):
        """Per-particle Kalman step for row y on the observed entries obs.

        Returns ll (S,) log predictive densities, the mean and covariance decrements (S, oN) and
        (S, oN, oN), and the whitened squared innovation (S,).
        """
        S, oN = self._m.shape
        N = self._N
        o = oN // N
        psi = self._basis(self._z)  # (S, N)
        no = obs.size
        # H^T (S, oN, no): column j holds psi on the block of observed DoF obs[j]
        Ht = np.zeros((S, o, N, no))
        Ht[:, obs, :, np.arange(no)] = psi[None, :, :]
        Ht = Ht.reshape(S, oN, no)
        CH = np.matmul(self._C, Ht)  # C H^T, (S, oN, no)
        # innovation covariance H C H^T + R (S, no, no) and innovation e (S, no)
        Sv = np.matmul(np.swapaxes(Ht, 1, 2), CH)
        Sv = symmetrize(Sv) + np.diag(self._noise_o[obs])
        Hm = np.einsum("siN,sN->si", self._m.reshape(S, o, N), psi)[:, obs]
        e = y[obs][None, :] - Hm
        L = chol_batched(Sv, what="innovation covariance of an observation")
        Linv = np.linalg.inv(L)
        ze = np.einsum("sij,sj->si", Linv, e)
        with np.errstate(over="ignore", invalid="ignore"):  # a huge innovation -> d2 = inf, ll = -inf
            d2 = np.sum(ze * ze, axis=1)
        logdet = 2.0 * np.sum(np.log(np.diagonal(L, axis1=1, axis2=2)), axis=1)
        ll = -0.5 * (obs.size * LOG2PI + logdet + d2)  # eq. (20)-(22), one row
        G = np.matmul(CH, np.swapaxes(Linv, 1, 2))  # C H^T L^-T, (S, oN, no)
        dm = np.einsum("sai,si->sa", G, ze)
        if self._buf is None or self._buf.shape != self._C.shape:
            self._buf = np.empty_like(self._C)
        dC = np.matmul(G, np.swapaxes(G, 1, 2), out=self._buf)
        return ll, dm, dC, d2

    def _ess(self) -> float:
        w = np.exp(self._logw)
        return float(1.0 / np.sum(w * w))

    def _resample(self) -> None:
        """Systematic resampling: one uniform, S evenly spaced pointers into the cumulative weights."""
        S = self.n_particles
        w = np.exp(self._logw - np.max(self._logw))
        cdf = np.cumsum(w / w.sum())
        cdf[-1] = 1.0
        idx = np.searchsorted(cdf, (self._rng.random() + np.arange(S)) / S)
        idx = np.minimum(idx, S - 1)
        for name in ("_alpha", "_z", "_tau", "_moving", "_m", "_C"):
            setattr(self, name, getattr(self, name)[idx].copy())
        self._logw = np.full(S, -math.log(S))

    def _summary(self, ess, ll_row, outlier, resampled) -> TrackState:
        w = np.exp(self._logw)
        w = w / w.sum()
        zm = float(w @ self._z)
        zv = max(float(w @ (self._z - zm) ** 2), 0.0)
        zd = np.where(self._moving, self._zdot(self._tau, self._alpha), 0.0)
        zdm = float(w @ zd)
        zdv = max(float(w @ (zd - zdm) ** 2), 0.0)
        return TrackState(z_mean=zm, z_sd=math.sqrt(zv), zdot_mean=zdm, zdot_sd=math.sqrt(zdv),
                          p_stopped=float(w @ (~self._moving)), alpha_mean=w @ self._alpha, ess=ess,
                          log_evidence=self._log_ev, log_lik_row=ll_row, outlier=outlier,
                          resampled=resampled, n_rows=self.n_rows)

    # ------------------------------------------------------------------------------------------
    @property
    def state(self) -> TrackState | None:
        """The last `update`'s TrackState (None before the first row)."""
        return self._state

    @property
    def weights(self) -> np.ndarray:
        """Normalised particle weights, shape (S,)."""
        w = np.exp(self._logw)
        return w / w.sum()

    @property
    def particles(self) -> dict:
        """Copies of the particle states: z (S,), tau (S,), moving (S,), alpha (S, P)."""
        return {"z": self._z.copy(), "tau": self._tau.copy(), "moving": self._moving.copy(),
                "alpha": self._alpha.copy()}

    def alpha_posterior(self) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean (P,) and covariance (P, P) of the phase parameters given the rows so far
        (the MultiPhase model online: alpha of zdot = phi^T alpha conditioned on the rows)."""
        w = self.weights
        m = w @ self._alpha
        d = self._alpha - m
        return m, symmetrize((w[:, None] * d).T @ d)

    def predict(self, steps=10, *, out_dims=None, return_var: bool = True,
                dt: float | None = None) -> TrackPrediction:
        """Moment-matched prediction (eq. 23-26) at row offsets from the current row.

        Each particle is extrapolated in its current mode (a stopped particle stays where it is,
        a moving one follows its own alpha) and predicts with its weight posterior; the mixture
        over the particle weights is moment matched.

        Parameters
        ----------
        steps : int H (offsets 0..H) or array_like of int offsets >= 0
        out_dims : sequence of int, DoFs to compute (default all); the others are NaN
        return_var : bool, False skips the variance (NaN), which is much cheaper
        dt : float, step (s) between offsets (default the model's dt)

        Returns
        -------
        TrackPrediction
        """
        model = self.model
        D, N = model.n_dofs, self._N
        dt = model.dt_ if dt is None else float(dt)
        if not math.isfinite(dt) or dt <= 0:
            raise InvalidInputError(f"dt must be a finite float > 0 (s), got {dt!r}")
        st = np.atleast_1d(np.arange(int(steps) + 1) if np.ndim(steps) == 0 else np.asarray(steps))
        if st.ndim != 1 or not st.size or np.any(st < 0) or np.any(st != np.round(st)):
            raise InvalidInputError(f"steps must be an int >= 0 or a list of int offsets >= 0, got {steps!r}")
        st = st.astype(int)
        out = tuple(range(D)) if out_dims is None else tuple(int(d) for d in out_dims)
        if not out or any(d < 0 or d >= D for d in out) or len(set(out)) != len(out):
            raise InvalidInputError(f"out_dims must be distinct DoF indices in [0, {D}), got {list(out)}")
        w = self.weights
        # phase of every particle at the offsets: Euler steps of eq. (11) in the current mode
        H = int(st.max())
        k = np.arange(H)
        tau = self._tau[:, None] + dt * k[None, :]
        zd = np.where(self._moving[:, None],
                      np.broadcast_to(self._zdot(tau, self._alpha[:, None, :]), tau.shape), 0.0)
        Z = np.concatenate([self._z[:, None], self._z[:, None] + dt * np.cumsum(zd, axis=1)], axis=1)
        Z = np.minimum(Z, 1.0)[:, st]  # (S, R)
        z_mean = w @ Z
        z_var = np.maximum(w @ (Z - z_mean) ** 2, 0.0)
        Psi = self._basis(Z)  # (S, R, N)
        S, R = Z.shape
        Ui = np.concatenate([d * N + np.arange(N) for d in out])
        JU = self._J[Ui]  # (nU N, oN)
        mu_U = self._mu[Ui] + (self._m - self._mu_o) @ JU.T  # w = mu + J (w_o - mu_o), (S, nU N)
        nu = len(out)
        means = np.einsum("srn,sdn->srd", Psi, mu_U.reshape(S, nu, N))  # eq. (25)
        mean = np.einsum("s,srd->rd", w, means)  # eq. (23)
        mean_full = np.full((R, D), np.nan)
        var_full = np.full((R, D), np.nan)
        mean_full[:, list(out)] = mean
        if return_var:
            # psi^T (S_cond_dd + J_d C J_d^T) psi per particle, row and DoF (eq. 26 without noise)
            Sc = self._S_cond_blocks[list(out)]  # (nU, N, N)
            v0 = np.einsum("srn,dnm,srm->srd", Psi, Sc, Psi)
            V = np.einsum("srn,dno->srdo", Psi, JU.reshape(nu, N, -1)).reshape(S, R * nu, -1)
            v1 = np.einsum("sio,sio->si", np.matmul(V, self._C), V).reshape(S, R, nu)
            dev = means - mean[None]
            var = np.einsum("s,srd->rd", w, np.maximum(v0 + v1, 0.0) + dev * dev)  # eq. (24)
            var_full[:, list(out)] = (var + self._noise[list(out)]) * self._vscale[list(out)]
        return TrackPrediction(steps=st, t=st * dt, z_mean=z_mean, z_var=z_var, mean=mean_full,
                               var=var_full)

    def predict_at(self, z, *, out_dims=None) -> np.ndarray:
        """Moment-matched mean (eq. 23, 25) of the DoFs at given phases, the same for every
        particle: sum_s w_s Psi(z) E[w | particle s's rows].

        Parameters
        ----------
        z : array_like, shape (R,), phases in [0, 1]
        out_dims : sequence of int, DoFs to compute (default all); the others are NaN

        Returns
        -------
        ndarray, shape (R, D)
        """
        model = self.model
        D, N = model.n_dofs, self._N
        z = np.atleast_1d(np.asarray(z, dtype=float))
        if z.ndim != 1 or not z.size or not np.all(np.isfinite(z)) or np.any((z < 0) | (z > 1)):
            raise InvalidInputError(f"z must be a 1-d array of phases in [0, 1], got {z!r}")
        out = tuple(range(D)) if out_dims is None else tuple(int(d) for d in out_dims)
        if not out or any(d < 0 or d >= D for d in out) or len(set(out)) != len(out):
            raise InvalidInputError(f"out_dims must be distinct DoF indices in [0, {D}), got {list(out)}")
        Ui = np.concatenate([d * N + np.arange(N) for d in out])
        m_bar = self.weights @ self._m  # the mixture is linear in the weight means
        mu_U = self._mu[Ui] + self._J[Ui] @ (m_bar - self._mu_o)
        mean = np.full((z.size, D), np.nan)
        mean[:, list(out)] = self._basis(z) @ mu_U.reshape(len(out), N).T
        return mean
