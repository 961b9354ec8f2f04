"""ProMP: a learned distribution over basis weights and phase parameters; fit, predict, save / load."""

from __future__ import annotations

import warnings

import numpy as np

from handover_sim.errors import (
    InvalidInputError, NotFittedError, PhaseModelError, ShapeError, UnknownNameError)
from handover_sim.promp import calibrate as calib
from handover_sim.promp import learn, learn_phase, observation, store
from handover_sim.promp._threads import single_blas_thread
from handover_sim.promp.basis import GaussianBasis
from handover_sim.promp.gaussian import as_rng, mvn_logpdf, sample_mvn, symmetrize
from handover_sim.promp.infer import OnlinePredictor
from handover_sim.promp.observation import PRIOR_SPREAD_WARN, PriorSpreadWarning, prior_spread
from handover_sim.promp.phase import LinearPhase, MultiPhase
from handover_sim.promp.posterior import Conditioner, Prediction, check_dims
from handover_sim.promp.store import FILE_FORMAT, FILE_VERSION

__all__ = ["ProMP", "FILE_FORMAT", "FILE_VERSION", "PriorSpreadWarning", "PRIOR_SPREAD_WARN"]

_METHODS = ("em", "lstsq")
_PROPOSALS = ("constrained", "posterior", "prior")
_SAMPLINGS = ("auto", "grid", "prior")
def _check_noise_var(noise_var, n_dofs: int) -> np.ndarray:
    """Per-DoF noise variances as a new (D,) array (a scalar is broadcast); finite and > 0."""
    nv = np.asarray(noise_var, dtype=float)
    if nv.ndim == 0:
        nv = np.full(n_dofs, float(nv))
    if nv.shape != (n_dofs,):
        raise ShapeError(f"noise_var must have shape ({n_dofs},), got {nv.shape}")
    if not np.all(np.isfinite(nv)) or np.any(nv <= 0):
        raise InvalidInputError(f"noise_var must be finite and > 0, got {nv}")
    return nv.copy()


def _check_dt(dt) -> float:
    try:
        dt = float(dt)
    except (TypeError, ValueError):
        raise InvalidInputError(f"dt must be a float > 0 (s), got {dt!r}")
    if not np.isfinite(dt) or dt <= 0:
        raise InvalidInputError(f"dt must be a finite float > 0 (s), got {dt!r}")
    return dt


def _take_observed(op: OnlinePredictor, observed, dims: tuple) -> OnlinePredictor:
    """``op`` with the rows ``observed`` (m, len(dims)) taken in at once (None: none)."""
    if observed is not None:
        Y = np.array(observed, dtype=float)
        if Y.ndim != 2 or Y.shape[1] != len(dims):
            raise ShapeError(f"observed must have shape (m, {len(dims)}) for dims {list(dims)}, got {Y.shape}")
        if Y.shape[0]:
            op._set_batch(Y)
    return op


class ProMP:
    """Probabilistic movement primitive with a phase model, learned from partial demos (Sec. III).

    Parameters
    ----------
    n_dofs : int
        Number D of degrees of freedom.
    n_basis : int
        Number N of normalized Gaussian basis functions per DoF (default 20, as in the paper).
    phase : LinearPhase or MultiPhase, optional
        Phase model (default `LinearPhase()`).
    basis_width : float, optional
        Std of each basis function in phase units (default: centre spacing 1 / (N - 1)).
    noise_var : array_like (D,), optional
        Fixed observation-noise variance per DoF (units^2), used by the EM and by inference.
        Default None: the EM learns sigma_d^2 per DoF (`noise_var_`, the within-demo residual) and
        `fit` calibrates the noise inference assumes (`predict_noise_var_`, see
        `handover_sim.promp.calibrate`).
    cov_prior : float, optional
        kappa >= 0, strength (in pseudo-demos) of the inverse-Wishart-type prior on Sigma_w:
        Sigma_w = (K S + kappa T) / (K + kappa), T = block-diag(v_d I_N), v_d the mean weight variance
        of DoF d in the initial least-squares fit; 0 = plain eq. (10). Given: used by the EM and by
        inference. Default None: the EM uses 1 pseudo-demo (keeps Sigma_w PD with K < D N) and
        `fit` calibrates the strength inference uses (`prior_strength_`, `Sigma_w_predict_`).
    phase_sampling : "auto", "grid" or "prior"
        Default phase samples of `predict` / `online`: "grid" is an evenly spaced design over the
        prior's support (mean +- 3 std and the demos' alphas, weighted by the prior density; for
        MultiPhase a Latin hypercube over the prior's quantiles), which does not miss a sharp
        posterior; "prior" is the paper's random draws from N(mu_alpha, Sigma_alpha) (eq. 19);
        "auto" (default) = "grid" when `fit` calibrated the observation model, else "prior".
    noise_floor : float
        Learned sigma_d^2 is kept >= noise_floor * (variance of DoF d's observed values)
        (default 1e-8), so that noise-free data cannot collapse the likelihood.
    ridge : float
        Relative ridge of the least-squares fits: lam = ridge * tr(Psi^T Psi) / N (default 1e-6).
    n_phase_samples : int
        Number S of alpha_j drawn per iteration by the MultiPhase EM (eq. 12-18), default 20.
    alpha_init_spread : float
        MultiPhase EM with the "posterior" or "prior" proposal: initial Sigma_alpha = sample
        covariance of the demos' constant rates plus (alpha_init_spread * mean rate)^2 I (default
        0.3), so that the samples explore. Not used by "constrained", which starts from
        registered phases (`learn_phase.register_phases`) and their sample covariance.
    phase_proposal : "constrained", "posterior" or "prior"
        MultiPhase EM sampling (see `learn_phase.em_multi`): "prior" is the paper's (every demo weighs the
        same S draws from N(mu_alpha, Sigma_alpha)); "posterior" draws each demo's samples around
        its current E[alpha | D_i] and importance-weights them; "constrained" (default) starts
        from phases registered to the mean shape, keeps every demo's alpha on its end hyperplane
        c_i^T alpha = 1 (a whole demo reaches z = 1 at its last row, eq. 1 generalised), draws
        from a defensive mixture of the conditional prior and a local proposal, and stops when
        the Monte Carlo objective no longer rises beyond its standard error.
    phase_proposal_scale : float
        Std of the per-demo proposal in units of Sigma_alpha's (default 0.5).

    Attributes (after `fit` or `load`)
    ----------------------------------
    mu_w_ : (D N,), Sigma_w_ : (D N, D N) PD; weight order is DoF-major (w[d * N + n]).
    noise_var_ : (D,), mu_alpha_ : (P,), Sigma_alpha_ : (P, P); for LinearPhase (and lstsq) the mean
        and sample variance (ddof 1) of the demos' alpha_i = 1 / T_i (eq. 1) plus (1e-3 mean)^2,
        for MultiPhase EM eq. (17)-(18)
    predict_noise_var_ : (D,) the noise inference assumes (calibrated; = noise_var_ or the given
        noise_var when not calibrated)
    predict_var_scale_ : (D,) factor on the predicted variance of each DoF (calibrated for the
        observed target DoFs under ``calibrate_criterion`` "split" or "mean", else 1; see
        `handover_sim.promp.calibrate`); applied when inference uses the calibrated values
    prior_strength_ : float or None, calibrated kappa of inference (None: Sigma_w_ as fitted)
    mu_w_predict_ : (D N,), Sigma_w_predict_ : (D N, D N) the weight mean and covariance inference
        uses (refitted under the calibrated noise, see `fit`)
    weight_scatter_ : (D N, D N) or None, the final E-step's moment S (eq. 10) behind Sigma(kappa) of
        ``predict(prior_strength=kappa)``; every fit has it (one E-step on first use when the fit did
        not calibrate); None: loaded from a file without it
    cov_prior_ : float, the kappa the EM used
    phase_sampling_ : "grid" or "prior", the default of predict / online
    calibration_ : dict or None, the calibration's record (choices, score, cost; see `calibrate`)
    alphas_ : (K, P) per-demo phase parameters (eq. 1; posterior mean eq. 16 for MultiPhase)
    durations_ : (K,) demo durations (T_i - 1) dt in s
    log_likelihood_history_ : list of float, EM objective per iteration (eq. 2 plus log p(Sigma_w),
        which is eq. 2 exactly when cov_prior = 0); it never decreases for LinearPhase.
    data_log_likelihood_history_ : list of float, eq. (2) alone
    n_iter_ : int, converged_ : bool, dt_ : float, method_ : str
    """

    def __init__(self, n_dofs: int, *, n_basis: int = 20, phase=None, basis_width: float | None = None,
                 noise_var=None, cov_prior: float | None = None, noise_floor: float = 1e-8,
                 ridge: float = 1e-6, n_phase_samples: int = 20, alpha_init_spread: float = 0.3,
                 phase_proposal: str = "constrained", phase_proposal_scale: float = 0.5,
                 phase_sampling: str = "auto"):
        if not isinstance(n_dofs, (int, np.integer)) or n_dofs < 1:
            raise InvalidInputError(f"n_dofs must be an int >= 1, got {n_dofs!r}")
        self.n_dofs = int(n_dofs)
        self.basis_ = GaussianBasis(n_basis, width=basis_width)
        self.n_basis = self.basis_.n_basis
        self.basis_width = basis_width
        if phase is None:
            phase = LinearPhase()
        if not isinstance(phase, (LinearPhase, MultiPhase)):
            raise InvalidInputError(f"phase must be a LinearPhase or MultiPhase, got {type(phase).__name__}")
        self.phase = phase
        self.phase_ = phase
        if noise_var is not None:
            noise_var = _check_noise_var(noise_var, self.n_dofs)
        self.noise_var = noise_var
        for name, v in (("cov_prior", learn.EM_KAPPA if cov_prior is None else cov_prior),
                        ("noise_floor", noise_floor), ("ridge", ridge),
                        ("alpha_init_spread", alpha_init_spread)):
            if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) or v < 0:
                raise InvalidInputError(f"{name} must be a finite float >= 0, got {v!r}")
        self.cov_prior = None if cov_prior is None else float(cov_prior)
        if phase_sampling not in _SAMPLINGS:
            raise UnknownNameError("phase sampling", phase_sampling, _SAMPLINGS)
        self.phase_sampling = phase_sampling
        self.noise_floor = float(noise_floor)
        self.ridge = float(ridge)
        if not isinstance(n_phase_samples, (int, np.integer)) or n_phase_samples < 1:
            raise InvalidInputError(f"n_phase_samples must be an int >= 1, got {n_phase_samples!r}")
        self.n_phase_samples = int(n_phase_samples)
        self.alpha_init_spread = float(alpha_init_spread)
        if phase_proposal not in _PROPOSALS:
            raise UnknownNameError("phase proposal", phase_proposal, _PROPOSALS)
        self.phase_proposal = phase_proposal
        if not np.isfinite(phase_proposal_scale) or phase_proposal_scale <= 0:
            raise InvalidInputError(f"phase_proposal_scale must be a finite float > 0, got {phase_proposal_scale!r}")
        self.phase_proposal_scale = float(phase_proposal_scale)
        self._cond_cache: dict = {}

    # ------------------------------------------------------------------------------------------
    @property
    def is_fitted(self) -> bool:
        return hasattr(self, "mu_w_")

    def _require_fitted(self) -> None:
        if not self.is_fitted:
            raise NotFittedError("this ProMP is not fitted yet; call fit(demos, dt) or ProMP.load(path)")

    @property
    def max_duration_(self) -> float:
        """Longest movement (s) the model allows: the phase's t_max, else 2 x the longest demo."""
        self._require_fitted()
        if self.phase_.t_max is not None:
            return float(self.phase_.t_max)
        return 2.0 * float(np.max(self.durations_))

    @property
    def weight_scatter_(self):
        S = self.__dict__.get("_weight_scatter")
        if isinstance(S, observation.DeferredScatter):  # a fit without calibration: S computed on first use
            S = self._weight_scatter = S()
        return S

    @weight_scatter_.setter
    def weight_scatter_(self, value):
        self._weight_scatter = value

    def _max_steps(self, dt: float) -> int:
        return int(np.floor(self.max_duration_ / dt + 1e-9)) + 1

    def _conditioner(self, dims: tuple, prior_key=None) -> Conditioner:
        """Prior of inference restricted to `dims`: Sigma_w_predict_ (prior_key None) or
        Sigma(kappa) of `calibrate.shrunk` for prior_key = kappa (cached per dims and key)."""
        key = (dims, prior_key)
        if key not in self._cond_cache:
            if prior_key is None:
                Sig = self.Sigma_w_predict_
            else:
                Sig = calib.shrunk(self.weight_scatter_, self.cov_prior_target_, len(self.durations_),
                                   prior_key)
            self._cond_cache[key] = Conditioner(self.mu_w_predict_, Sig, self.n_basis, dims)
        return self._cond_cache[key]

    def _inference(self, noise_var, prior_strength):
        """(noise (D,) or None, prior key) of one predict / online call: the caller's values, else
        the calibrated ones (None)."""
        if noise_var is not None:
            noise_var = _check_noise_var(noise_var, self.n_dofs)
        if prior_strength is not None:
            try:
                k = float(prior_strength)
            except (TypeError, ValueError):
                k = float("nan")
            if not np.isfinite(k) or k < 0:
                raise InvalidInputError(f"prior_strength must be a finite float >= 0 pseudo-demos, got {prior_strength!r}")
            if getattr(self, "weight_scatter_", None) is None:
                # every fit keeps the moment S behind Sigma(kappa) (`observation`); a file may not
                raise InvalidInputError("prior_strength needs the E-step moment S (weight_scatter_) that every "
                                        "fit keeps; this model has none (loaded from a version-1 file, or "
                                        "from a file of a fit without calibration saved by an earlier "
                                        "release): refit it, or fix cov_prior in the constructor instead")
            prior_strength = k
        return noise_var, prior_strength

    # ------------------------------------------------------------------------------------------
    def _validate_demos(self, demos, dt: float) -> list:
        if isinstance(demos, np.ndarray) and demos.ndim == 3:
            demos = list(demos)
        if not isinstance(demos, (list, tuple)):
            raise InvalidInputError(f"demos must be a list of (T_i, {self.n_dofs}) arrays, got {type(demos).__name__}")
        if len(demos) < 2:
            raise InvalidInputError(f"fit needs at least 2 demos, got {len(demos)}")
        out = []
        for i, Y in enumerate(demos):
            try:
                Y = np.array(Y, dtype=float)  # a copy: the caller's array is never touched
            except (TypeError, ValueError):
                raise InvalidInputError(f"demo {i} is not a float array")
            if Y.ndim != 2 or Y.shape[1] != self.n_dofs:
                raise ShapeError(f"demo {i} must have shape (T_i, {self.n_dofs}), got {Y.shape}")
            if Y.shape[0] < 2:
                raise InvalidInputError(f"demo {i} needs >= 2 rows, got {Y.shape[0]}")
            if np.any(np.isinf(Y)):
                raise InvalidInputError(f"demo {i} contains inf (use NaN for unobserved entries)")
            if np.all(np.isnan(Y)):
                raise InvalidInputError(f"demo {i} is all NaN (no observed entry)")
            if self.phase_.t_max is not None and (Y.shape[0] - 1) * dt > self.phase_.t_max + 1e-9:
                raise InvalidInputError(
                    f"demo {i} lasts {(Y.shape[0] - 1) * dt:.3f} s, longer than the phase's "
                    f"t_max {self.phase_.t_max:.3f} s")
            out.append(Y)
        allnan = [d for d in range(self.n_dofs) if all(np.all(np.isnan(Y[:, d])) for Y in out)]
        if allnan:
            raise InvalidInputError(f"DoFs {allnan} are unobserved in every demo; nothing to learn")
        return out

    @single_blas_thread
    def fit(self, demos, dt: float, *, method: str = "em", max_iter: int = 100,
            tol: float | None = 1e-7, rng=None, calibrate: bool = True, calibrate_dims=None,
            calibrate_fractions=(0.3, 0.5, 0.7), calibrate_target_dims=None,
            calibrate_refine: int = 0, calibrate_search: str = "sweep",
            calibrate_max_folds: int = calib.MAX_FOLDS, calibrate_loo="shared",
            calibrate_criterion: str = "split", calibrate_grid: int = calib.N_GRID,
            calibrate_spread: str = "contain", calibrate_refit: str = "search") -> "ProMP":
        """Learn mu_w, Sigma_w, sigma_d^2 and the phase distribution from demos.

        Parameters
        ----------
        demos : list of (T_i, D) float arrays at step dt, NaN = unobserved (any pattern)
        dt : float, time step (s)
        method : "em" (eq. 7-10, or 12-18 with MultiPhase) or "lstsq" (ridge regression baseline)
        max_iter : int, maximum EM iterations
        tol : float or None, stop when the objective changes by <= tol * max(1, |objective|);
            None runs max_iter iterations
        rng : int, Generator or None; used by the MultiPhase EM's phase samples
        calibrate : bool, learn the observation model of inference (the noise `predict_noise_var_`
            and the prior strength `prior_strength_`, those not fixed in the constructor) by
            leave-one-demo-out predictive likelihood (`handover_sim.promp.calibrate`); default True.
            False: inference uses the EM's noise_var_ and Sigma_w_, phase sampling "auto" = "prior"
            (the behaviour before calibration existed, exactly). Fewer than 3 demos: falls back to
            False with a CalibrationWarning.
        calibrate_dims : list of int, the DoFs observed in the held-out prefixes (default all);
            e.g. the DoFs the application observes when it predicts the others
        calibrate_fractions : tuple of float in (0, 1), observed fractions of each held-out demo;
            or a list of one such tuple per demo
        calibrate_target_dims : list of int, the DoFs whose unobserved rest is scored (default all);
            e.g. the DoFs the application predicts. Those outside ``calibrate_dims`` are never
            observed: their noise only widens their predicted band and is chosen per DoF
        calibrate_refine : int, rounds of phase-grid refinement in the calibration (default 0, as
            ``predict(refine=0)``); an application that predicts with ``refine=R`` passes R
        calibrate_search : "sweep" (default, every decade) or "climb" (fewer evaluations, may stop at a
            local optimum; see `calibrate.calibrate`)
        calibrate_max_folds : int >= 3, held-out demos scored at most (evenly spaced over the demos)
        calibrate_loo : "shared" (default), "exact" or int n, the moments behind the held-out demos'
            priors: those of the EM on all demos (the held-out demo's own removed), of the fit
            repeated on the other K - 1 demos (K more EMs), or of n EM iterations on them
            warm-started at the EM on all demos (see `calibrate`)
        calibrate_criterion : "split" (default), "log" or "mean", what the noise of the observed
            DoFs and kappa maximise: "log" the held-out log score of the target entries; "mean"
            the log score of their errors from the predicted mean with one error variance per
            held-out prefix, profiled out (for an application that uses the mean of DoFs it never
            observes, e.g. a robot's joints predicted from a person's wrist); "split" the noise by
            the log score and kappa by the mean's. Under "split" and "mean" the observed target
            DoFs' predicted variance gets a calibrated factor (`predict_var_scale_`; see
            `handover_sim.promp.calibrate`); under "split" the noise is then chosen again by the
            log score at that kappa, and kappa again by the mean's (see "The default of `ProMP.fit`")
        calibrate_grid : int >= 2, phase grid points per held-out demo (default 50, the phase
            samples of `predict`'s default ``n_samples``): the calibration integrates the phase as
            the prediction will, so an application that predicts with fewer samples passes that
            number (a coarser grid makes the held-out predictions worse than the application's)
        calibrate_spread : "contain" (default) or "warn", when the calibrated weight prior predicts at
            some phase a trajectory variance over PRIOR_SPREAD_WARN times a DoF's variance in the
            demos (weights seen only through basis-function tails, where the demos' gaps overlap):
            "contain" raises the noise of that DoF's refit by half-decades and refits until it does
            not, restarting its weights at the prior scale if the top of the noise range does not
            suffice (recorded in ``calibration_["spread_raised"]``; see
            `observation.fit_observation_model`, step 5; only when neither ``noise_var`` nor
            ``cov_prior`` is fixed); "warn" keeps the calibration's choice. Either way a prior
            still that wide raises PriorSpreadWarning
        calibrate_refit : "search" (default) or "calibrated", the noise under which the weights
            are refitted once the noise of inference r is chosen: the best of
            `calibrate.REFIT_MULTIPLES` x r (1, 3, 10, 30, and 100, 300, 1000 in turn while the
            largest tried is the best and some held-out prefix is gap-free; 1000 chosen warns) by
            the held-out criterion of inference at r, scored on the held-out prefixes whose
            evidence has no gap (the gapped ones
            prefer the smallest refit noise where complete movements do not), recorded in
            ``calibration_["refit_search"]``; or r itself ("calibrated", the default before, and
            the handover's). Only when ``noise_var`` is not fixed. See
            `observation.fit_observation_model`, step 4b

        Returns
        -------
        self
        """
        dt = _check_dt(dt)
        if method not in _METHODS:
            raise UnknownNameError("fit method", method, _METHODS)
        if not isinstance(max_iter, (int, np.integer)) or max_iter < 0:
            raise InvalidInputError(f"max_iter must be an int >= 0, got {max_iter!r}")
        if tol is not None and (not np.isfinite(tol) or tol < 0):
            raise InvalidInputError(f"tol must be None or a finite float >= 0, got {tol!r}")
        if calibrate_criterion not in calib.CRITERIA:
            raise UnknownNameError("calibration criterion", calibrate_criterion, calib.CRITERIA)
        if calibrate_refit not in observation.REFIT_MODES:
            raise UnknownNameError("calibrate_refit", calibrate_refit, observation.REFIT_MODES)
        if calibrate_spread not in observation.SPREAD_MODES:
            raise UnknownNameError("calibrate_spread", calibrate_spread, observation.SPREAD_MODES)
        if (not isinstance(calibrate_grid, (int, np.integer)) or isinstance(calibrate_grid, bool)
                or calibrate_grid < 2):
            raise InvalidInputError(f"calibrate_grid must be an int >= 2 (phase grid points), got {calibrate_grid!r}")
        if (not isinstance(calibrate_max_folds, (int, np.integer)) or isinstance(calibrate_max_folds, bool)
                or calibrate_max_folds < 3):
            raise InvalidInputError(f"calibrate_max_folds must be an int >= 3 (held-out demos scored; the "
                                    f"held-out scheme needs 3, as fit needs 3 demos), got {calibrate_max_folds!r}")
        if not (calibrate_loo in ("shared", "exact") or (isinstance(calibrate_loo, (int, np.integer))
                                                          and not isinstance(calibrate_loo, bool)
                                                          and calibrate_loo >= 0)):
            raise InvalidInputError(f"calibrate_loo must be 'shared', 'exact' or an int >= 0 (EM iterations), "
                                    f"got {calibrate_loo!r}")
        Ys = self._validate_demos(demos, dt)
        D, N = self.n_dofs, self.n_basis
        phase = self.phase_
        K = len(Ys)
        alphas = np.stack([phase.alpha_from_demo(Y.shape[0], dt) for Y in Ys])  # eq. (1), (K, P)
        registered = (method == "em" and isinstance(phase, MultiPhase)
                      and self.phase_proposal == "constrained")
        if registered:  # start the MultiPhase EM from phases registered to the mean shape
            alphas = learn_phase.register_phases(Ys, dt, self.basis_, phase, alphas, ridge=self.ridge)
        stats = [learn.demo_stats(self.basis_(phase.z(a, Y.shape[0], dt)[0]), Y)
                 for a, Y in zip(alphas, Ys)]
        allv = np.concatenate([Y for Y in Ys])
        data_var = np.nanvar(allv, axis=0)
        floor = self.noise_floor * np.maximum(data_var, 1e-12)
        fixed = self.noise_var
        # initial estimate / lstsq baseline
        if method == "lstsq":
            W = learn.fit_lstsq(stats, ridge=self.ridge)
        else:
            W = learn.init_from_lstsq(stats, ridge=self.ridge)
        kappa_em = learn.EM_KAPPA if self.cov_prior is None else self.cov_prior
        mu0, Sigma0, target = learn.gaussian_from_weights(W, D, kappa=kappa_em)
        if kappa_em == 0:
            target = np.maximum(np.diag(Sigma0).reshape(D, N).mean(axis=1), 1e-12)
        noise0 = fixed.copy() if fixed is not None else learn.residual_noise(stats, W, floor)
        mu_a = alphas.mean(axis=0)
        Sa = np.atleast_2d(np.cov(alphas.T, ddof=1)) if K > 1 else np.zeros((alphas.shape[1],) * 2)
        a_floor = (1e-3 * float(np.mean(np.abs(mu_a)))) ** 2
        Sigma_a = symmetrize(Sa) + a_floor * np.eye(alphas.shape[1])
        if method == "lstsq":
            _, _, ll = learn.e_step(stats, mu0, Sigma0, noise0, need_cov=False)
            res = learn.EMResult(mu=mu0, Sigma=Sigma0, noise=noise0,
                                 history=[float(np.sum(ll)) + learn.log_prior_sigma(Sigma0, target, kappa_em)],
                                 data_history=[float(np.sum(ll))], n_iter=0, converged=True)
        elif isinstance(phase, LinearPhase):
            res = learn.em_single(stats, mu0, Sigma0, noise0, target_var=target, kappa=kappa_em,
                                  noise_fixed=fixed, noise_floor=floor, max_iter=int(max_iter), tol=tol)
        else:
            spread = 0.0 if registered else self.alpha_init_spread  # registered alphas carry their spread
            Sigma_a0 = Sigma_a + (spread * np.mean(np.abs(mu_a))) ** 2 * np.eye(mu_a.shape[0])
            res = learn_phase.em_multi(Ys, dt, self.basis_, phase, mu0, Sigma0, noise0, mu_a, Sigma_a0,
                                 target_var=target, kappa=kappa_em, noise_fixed=fixed,
                                 noise_floor=floor, max_iter=int(max_iter), tol=tol,
                                 n_phase_samples=self.n_phase_samples, rng=rng, alpha_var_floor=a_floor,
                                 proposal=self.phase_proposal, proposal_scale=self.phase_proposal_scale)
            mu_a, Sigma_a, alphas = res.mu_alpha, res.Sigma_alpha, res.alphas
        self.mu_w_ = res.mu
        self.Sigma_w_ = res.Sigma
        self.noise_var_ = res.noise
        self.mu_alpha_ = np.asarray(mu_a, dtype=float)
        self.Sigma_alpha_ = np.asarray(Sigma_a, dtype=float)
        self.alphas_ = np.asarray(alphas, dtype=float)
        self.durations_ = np.array([(Y.shape[0] - 1) * dt for Y in Ys])
        self.log_likelihood_history_ = [float(v) for v in res.history]
        self.data_log_likelihood_history_ = [float(v) for v in res.data_history]
        self.n_iter_ = int(res.n_iter)
        self.converged_ = bool(res.converged)
        self.dt_ = dt
        self.method_ = method
        self.cov_prior_target_ = np.asarray(target, dtype=float)
        self.cov_prior_ = float(kappa_em)
        observation.fit_observation_model(
            self, Ys, dt, stats, bool(calibrate), calibrate_dims, calibrate_fractions, calibrate_target_dims,
            int(calibrate_refine), calibrate_search, int(calibrate_max_folds), floor=floor, loo=calibrate_loo,
            max_iter=int(max_iter), tol=tol, criterion=calibrate_criterion, n_grid=calibrate_grid,
            spread=calibrate_spread, data_var=data_var, refit=calibrate_refit)
        self._cond_cache = {}
        wide = [(d, r, z, v) for d, (r, z, v) in enumerate(prior_spread(self.basis_, self.Sigma_w_predict_, D,
                                                                          data_var)) if r > PRIOR_SPREAD_WARN]
        if wide:
            if self.calibration_ is None:  # the paper's inference (or too few demos to calibrate)
                remedy = "fit with the noise and prior strength calibrated (the default) to contain it, "
            elif calibrate_spread == "warn" and self.noise_var is None and self.cov_prior is None:
                remedy = "fit with calibrate_spread='contain' (the default), "
            else:  # contained as far as it goes, or values fixed by the caller
                remedy = ""
            warnings.warn("the weight prior inference uses (Sigma_w_predict_) predicts a trajectory variance "
                          + "; ".join(f"of DoF {d} of {v:.3g} at phase {z:.2f}, {r:.0f}x its variance in the demos "
                                      f"({data_var[d]:.3g})" for d, r, z, v in wide)
                          + f" (warning above {PRIOR_SPREAD_WARN:g}x): weights seen only through basis-function "
                          "tails, e.g. where the demos' gaps overlap, can make predictions swing there; "
                          + remedy + "noise_var set by hand, fewer basis functions or demos with shorter gaps",
                          PriorSpreadWarning, stacklevel=3)  # the caller of fit (through its thread wrapper)
        return self

    # ------------------------------------------------------------------------------------------
    def _phase_samples(self, n_samples, rng, alpha, proposal=None, sampling=None):
        """(alphas (S, P), fixed, log importance weights or None) from the phase prior (the design
        ``sampling``, default the model's `phase_sampling_`), from a Gaussian ``proposal`` (mean
        (P,), cov (P, P)), or the given alpha."""
        P = self.mu_alpha_.shape[0]
        if alpha is not None:
            a = np.atleast_1d(np.asarray(alpha, dtype=float))
            if a.shape != (P,):
                raise ShapeError(f"alpha must be a scalar or shape ({P},), got {np.shape(alpha)}")
            if not np.all(np.isfinite(a)):
                raise InvalidInputError(f"alpha must be finite, got {a}")
            if isinstance(self.phase_, LinearPhase) and a[0] <= 0:
                raise InvalidInputError(f"a linear phase needs alpha > 0 (1 / duration), got {a[0]}")
            if proposal is not None:
                raise InvalidInputError("give either alpha or proposal, not both")
            return a[None].copy(), True, None
        if not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
            raise InvalidInputError(f"n_samples must be an int >= 1, got {n_samples!r}")
        if proposal is None:
            sampling = self.phase_sampling_ if sampling is None else sampling
            if sampling not in ("grid", "prior"):
                raise UnknownNameError("phase sampling", sampling, ("grid", "prior"))
            if sampling == "prior":  # eq. (19): random draws from the prior (the paper)
                a = sample_mvn(self.mu_alpha_, self.Sigma_alpha_, int(n_samples), as_rng(rng))
                return self.phase_.clip_samples(a, self.max_duration_), False, None
            if P == 1:  # evenly spaced over the prior's support, quadrature weights
                a, log_iw = calib.phase_grid(
                    float(self.mu_alpha_[0]), float(self.Sigma_alpha_[0, 0]), int(n_samples),
                    a_min=1.0 / self.max_duration_,
                    span=(float(self.alphas_[:, 0].min()), float(self.alphas_[:, 0].max())))
                return a, False, log_iw
            # Latin hypercube over the prior's quantiles: stratified, weighted as prior samples
            from scipy.special import ndtri
            g = as_rng(rng)
            S = int(n_samples)
            u = (np.stack([g.permutation(S) for _ in range(P)], axis=1) + 0.5) / S
            a = self.mu_alpha_ + ndtri(u) @ np.linalg.cholesky(self.Sigma_alpha_).T
            return self.phase_.clip_samples(a, self.max_duration_), False, None
        m, C = self._check_proposal(proposal)
        a = self.phase_.clip_samples(sample_mvn(m, C, int(n_samples), as_rng(rng)), self.max_duration_)
        # importance weights p(alpha) / q(alpha), at the (rarely) clipped values
        log_iw = mvn_logpdf(a, self.mu_alpha_, self.Sigma_alpha_) - mvn_logpdf(a, m, C)
        return a, False, log_iw

    def _check_proposal(self, proposal):
        P = self.mu_alpha_.shape[0]
        try:
            m, C = proposal
            m = np.atleast_1d(np.asarray(m, dtype=float))
            C = np.atleast_2d(np.asarray(C, dtype=float))
        except (TypeError, ValueError):
            raise InvalidInputError(f"proposal must be (mean (P,), cov (P, P)), got {proposal!r}")
        if m.shape != (P,) or C.shape != (P, P):
            raise ShapeError(f"proposal must be (mean ({P},), cov ({P}, {P})), got shapes {m.shape}, {C.shape}")
        if not (np.all(np.isfinite(m)) and np.all(np.isfinite(C))) or np.any(np.linalg.eigvalsh(symmetrize(C)) <= 0):
            raise InvalidInputError(f"proposal must have a finite mean and a positive definite cov, got {m}, {C}")
        return m, symmetrize(C)

    def proposal_from(self, prediction, *, inflate: float = 2.0, min_std: float = 0.05):
        """A Gaussian proposal for phase samples around a prediction's phase posterior.

        Importance resampling refines the phase posterior when the prior's samples are too sparse
        where the likelihood is (an addition to the paper, which samples the prior only): the
        proposal has the posterior's weighted mean and covariance plus ``min_std`` squared times the
        prior covariance (one dominant sample has no spread), the whole scaled by ``inflate`` squared
        so that the new samples straddle the peak. Pass it as ``proposal=`` to :meth:`predict` or
        :meth:`online`; the samples are then weighted by p(alpha) / q(alpha) too.

        Parameters
        ----------
        prediction : Prediction or OnlinePredictor
            Anything with ``phase_samples`` (S, P) and their posterior ``weights`` (S,).
        inflate : float
            Factor (> 0) on the proposal's standard deviations.
        min_std : float
            Floor of the proposal's spread before inflation, as a fraction (> 0) of the prior's.

        Returns
        -------
        mean : ndarray, shape (P,)
        cov : ndarray, shape (P, P)
        """
        self._require_fitted()
        if not (np.isfinite(inflate) and inflate > 0 and np.isfinite(min_std) and min_std > 0):
            raise InvalidInputError(f"inflate and min_std must be > 0, got {inflate!r}, {min_std!r}")
        a = np.asarray(prediction.phase_samples, dtype=float)
        w = np.asarray(prediction.weights, dtype=float)
        if a.ndim != 2 or a.shape[1] != self.mu_alpha_.shape[0] or w.shape != (a.shape[0],):
            raise ShapeError(f"prediction must carry phase samples (S, {self.mu_alpha_.shape[0]}) and "
                             f"weights (S,), got {a.shape} and {w.shape}")
        w = w / w.sum()
        m = w @ a
        d = a - m
        C = (w[:, None] * d).T @ d + min_std ** 2 * self.Sigma_alpha_
        return m, symmetrize(C * inflate ** 2)

    @single_blas_thread
    def online(self, *, dims=None, n_samples: int = 50, rng=None, alpha=None,
               dt: float | None = None, proposal=None, observed=None, sampling: str | None = None,
               noise_var=None, prior_strength=None) -> OnlinePredictor:
        """An incremental predictor at the model's dt (or `dt`), observing DoFs `dims`.

        The phase samples are drawn exactly as `predict` draws them, so the same rng gives the
        same samples and the same prediction; ``proposal`` as in :meth:`predict`. ``observed``
        (m, len(dims)), optional: rows already seen, taken in at once (as `predict` does); then
        `update` goes on from row m. With a ``proposal`` from :meth:`proposal_from` of the old
        predictor, this resamples the phases of a running prediction. ``sampling``, ``noise_var``
        and ``prior_strength`` as in :meth:`predict`.
        """
        self._require_fitted()
        dims = check_dims(dims, self.n_dofs)
        dt = self.dt_ if dt is None else _check_dt(dt)
        nv, pk = self._inference(noise_var, prior_strength)
        alphas, fixed, log_iw = self._phase_samples(n_samples, rng, alpha, proposal, sampling)
        op = OnlinePredictor(self, dims, alphas, dt, fixed=fixed, log_iw=log_iw, noise_var=nv, prior_key=pk)
        return _take_observed(op, observed, dims)

    def online_phase(self, phase, alphas, *, dims=None, dt: float | None = None, log_iw=None,
                     observed=None) -> OnlinePredictor:
        """An incremental predictor whose phase samples ``alphas`` (S, phase.n_params) follow
        another phase model than the learned one (for example ``AcceleratingPhase``); weighted by
        p(D | alpha_j) (eq. 19-22) times exp(``log_iw``) (S,), if given. ``observed`` as in
        :meth:`online`. The calibrated observation model of inference."""
        self._require_fitted()
        dims = check_dims(dims, self.n_dofs)
        dt = self.dt_ if dt is None else _check_dt(dt)
        n = getattr(phase, "n_params", None)
        a = np.asarray(alphas, dtype=float)
        if not isinstance(n, int) or a.ndim != 2 or a.shape[1] != n or not a.shape[0]:
            raise ShapeError(f"alphas must have shape (S, {n}) for {phase!r}, got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise PhaseModelError("the phase model cannot be integrated: non-finite phase samples")
        if log_iw is not None:
            log_iw = np.asarray(log_iw, dtype=float)
            if log_iw.shape != (a.shape[0],) or np.isnan(log_iw).any():
                raise ShapeError(f"log_iw must have shape ({a.shape[0]},) without NaN, got {log_iw.shape}")
        nv, pk = self._inference(None, None)
        op = OnlinePredictor(self, dims, a, dt, log_iw=log_iw, noise_var=nv, prior_key=pk, phase=phase)
        return _take_observed(op, observed, dims)

    @single_blas_thread
    def predict(self, observed, dt: float, *, dims=None, n_samples: int = 50, rng=None, alpha=None,
                horizon: int | None = None, via=None, out_dims=None,
                return_cov: bool = False, return_var: bool = True, steps=None,
                proposal=None, refine: int = 0, refine_floor: float = 0.3,
                sampling: str | None = None, noise_var=None, prior_strength=None) -> Prediction:
        """Phase posterior and moment-matched prediction from the first rows of a movement.

        Parameters
        ----------
        observed : (m, len(dims)) float array, rows from the movement start at step dt, NaN allowed
        dt : float, step (s)
        dims : list of int, the observed DoFs (default: all)
        n_samples : int, number of phase samples alpha_j of the prior (eq. 19)
        rng : seed or Generator for the samples
        alpha : (P,) or scalar, condition with this phase only (one sample, weight 1)
        horizon, via, out_dims, return_cov, return_var, steps : see `OnlinePredictor.predict`
        proposal : (mean (P,), cov (P, P)), optional; draw the phase samples from this Gaussian
            instead of the prior and weight them by p(alpha) / q(alpha) as well (importance
            sampling; see `proposal_from`). Default: from the prior, as in the paper.
        refine : int, rounds of importance resampling after the first draw (default 0, the
            paper): each round draws `n_samples` new phases from `proposal_from` of the last
            round's posterior, with ``min_std = refine_floor / 2**r`` in round r; the prediction
            uses the last round's samples. It keeps the sample budget per round and finds phases
            the prior's few samples miss (e.g. a movement faster than any demonstration).
        refine_floor : float, the first round's spread floor (fraction of the prior's std)
        sampling : "grid" or "prior", optional; the design of the phase samples (default the
            model's `phase_sampling_`, see the constructor's ``phase_sampling``)
        noise_var : (D,) or float, optional; the observation noise inference assumes (default the
            calibrated `predict_noise_var_`)
        prior_strength : float, optional; kappa of Sigma(kappa) = (K S + kappa T) / (K + kappa)
            (`calibrate.shrunk`; default the calibrated `Sigma_w_predict_`)

        Returns
        -------
        Prediction
        """
        self._require_fitted()
        dt = _check_dt(dt)
        dims = check_dims(dims, self.n_dofs)
        Y = np.array(observed, dtype=float)
        if Y.ndim != 2 or Y.shape[1] != len(dims):
            raise ShapeError(f"observed must have shape (m, {len(dims)}) for dims {list(dims)}, got {Y.shape}")
        if not isinstance(refine, (int, np.integer)) or refine < 0:
            raise InvalidInputError(f"refine must be an int >= 0 rounds, got {refine!r}")
        rng = as_rng(rng)
        nv, pk = self._inference(noise_var, prior_strength)
        alphas, fixed, log_iw = self._phase_samples(n_samples, rng, alpha, proposal, sampling)
        op = OnlinePredictor(self, dims, alphas, dt, fixed=fixed, log_iw=log_iw, noise_var=nv, prior_key=pk)
        op._set_batch(Y)
        for r in range(0 if fixed else refine):
            prop = self.proposal_from(op, min_std=refine_floor / 2 ** r)
            alphas, _, log_iw = self._phase_samples(n_samples, rng, None, prop)
            op = OnlinePredictor(self, dims, alphas, dt, log_iw=log_iw, noise_var=nv, prior_key=pk)
            op._set_batch(Y)
        return op.predict(horizon=horizon, via=via, out_dims=out_dims, return_cov=return_cov,
                          return_var=return_var, steps=steps)

    # ------------------------------------------------------------------------------------------
    def save(self, path) -> None:
        """Write the model to an .npz file (atomic: temporary name, then rename); `promp.store`."""
        store.save(self, path)

    @classmethod
    def load(cls, path) -> "ProMP":
        """Read a model written by `save`; a corrupt or foreign file raises FileFormatError."""
        return store.load(cls, path)

    def __repr__(self) -> str:
        state = "fitted" if self.is_fitted else "unfitted"
        return f"ProMP(n_dofs={self.n_dofs}, n_basis={self.n_basis}, phase={self.phase_!r}, {state})"
