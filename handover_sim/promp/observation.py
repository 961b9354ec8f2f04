"""The second stage of `ProMP.fit`: the observation model of inference, learned from the training
demos (the method is `handover_sim.promp.calibrate`'s; this module applies it to a fitted model).

`fit_observation_model` sets the model's ``predict_noise_var_``, ``prior_strength_``,
``mu_w_predict_``, ``Sigma_w_predict_``, ``weight_scatter_``, ``calibration_`` and
``phase_sampling_``; `fold_moments` gives the weight moments behind each held-out demo's prior.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from handover_sim.promp import calibrate as calib
from handover_sim.promp import learn
from handover_sim.promp.posterior import check_dims
from handover_sim.promp.phase import LinearPhase

__all__ = ["fold_moments", "fit_observation_model", "prior_spread", "PriorSpreadWarning", "PRIOR_SPREAD_WARN",
           "SPREAD_MODES"]

# the weight prior of inference is "wide" where it predicts, at some phase, a trajectory variance this
# many times a DoF's variance over all demo rows: a spread no demo showed (see PriorSpreadWarning)
PRIOR_SPREAD_WARN = 10.0
SPREAD_MODES = ("contain", "warn")  # what fit does about a wide prior (see fit_observation_model, step 5)
REFIT_MODES = ("calibrated", "search")  # the noise of the weights' refit (fit_observation_model, step 4b)
SPREAD_STEP = 10.0 ** 0.5  # step 5 raises a wide DoF's noise by half a decade per refit


class PriorSpreadWarning(RuntimeWarning):
    """The fitted weight prior predicts a trajectory spread far beyond the demos'.

    Where most demos' gaps overlap, a weight is seen only through the tails of its Gaussian basis
    function; at a small noise those tails pin it to large values, Sigma_w gets variances far above
    the data's, and a prediction conditioned on a prefix can swing far out there. Held-out scores
    rarely see it (the held-out demos have their gaps in the same place)."""


def prior_spread(basis, Sigma, n_dofs, data_var, n_grid: int = 101):
    """Per DoF: the largest prior trajectory variance diag(Phi Sigma_d Phi^T) over the phase
    [0, 1] divided by the DoF's data variance, the phase where it occurs and the variance
    (ratio nan for a DoF of constant data)."""
    z = np.linspace(0.0, 1.0, n_grid)
    Phi = basis(z)
    N = Phi.shape[1]
    out = []
    for d in range(n_dofs):
        v = np.einsum("zn,nm,zm->z", Phi, Sigma[d * N:(d + 1) * N, d * N:(d + 1) * N], Phi)
        k = int(np.argmax(v))
        dv = float(data_var[d])
        out.append((float(v[k]) / dv if dv > 1e-12 else float("nan"), float(z[k]), float(v[k])))
    return out


def fold_moments(model, stats, mu, Sigma, noise, noise_fixed, loo, floor, max_iter, tol, *, record=None,
                  warm=None):
    """``fold_moments`` of `calibrate.calibrate`, the weight moments behind each held-out demo's
    prior: None for ``loo="shared"`` (the moments of the EM on all demos, the held-out demo's
    own removed); for ``"exact"`` `fit`'s procedure repeated on the K - 1 other demos (the
    least-squares start, its prior scale T, the EM with `fit`'s ``max_iter`` and ``tol``: the
    moments of ``ProMP.fit(other demos, calibrate=False)``; each fold's fit goes to the dict
    ``record``), or, with ``warm`` (such a dict), the fixed-noise refit warm-started at the
    fold's own fit; for
    an int n, n EM iterations on the K - 1 other demos warm-started at (mu, Sigma, noise)."""
    if loo == "shared":
        return None
    D = model.n_dofs
    kappa = model.cov_prior_

    def fm(i, rest):
        st = [stats[j] for j in rest]
        tv = model.cov_prior_target_
        if loo != "exact":
            res = learn.em_single(st, mu, Sigma, noise, target_var=tv, kappa=kappa, noise_fixed=noise_fixed,
                                  noise_floor=floor, max_iter=int(loo), tol=None)
        elif warm is not None:  # the refit of the second pass, on this fold's own fit
            r0, tv = warm[i]
            res = learn.em_single(st, r0.mu, r0.Sigma, noise_fixed, target_var=tv, kappa=kappa,
                                  noise_fixed=noise_fixed, noise_floor=floor, max_iter=max_iter, tol=tol)
        else:  # as fit: the least-squares start, the prior scale of these demos, the EM
            W = (learn.fit_lstsq if model.method_ == "lstsq" else learn.init_from_lstsq)(st, ridge=model.ridge)
            mu0, S0, tv = learn.gaussian_from_weights(W, D, kappa=kappa)
            if kappa == 0:
                tv = np.maximum(np.diag(S0).reshape(D, -1).mean(axis=1), 1e-12)
            n0 = noise_fixed.copy() if noise_fixed is not None else learn.residual_noise(st, W, floor)
            res = learn.em_single(st, mu0, S0, n0, target_var=tv, kappa=kappa, noise_fixed=noise_fixed,
                                  noise_floor=floor, max_iter=0 if model.method_ == "lstsq" else max_iter,
                                  tol=tol)
            if record is not None:
                record[i] = (res, tv)
        m, c = calib.weight_moments(st, res.mu, res.Sigma, res.noise)
        return m.mean(axis=0), calib.scatter(m, c), tv

    return fm


def _take_kappa_pass(rec, rec2, never, trace_key):
    """Merge a fixed-noise pass (kappa and the never-observed DoFs' noise chosen) into the record
    ``rec``; returns the noise (D,) it ends with."""
    rec[trace_key] = rec2["trace"]
    for k in ("prior_strength", "score", "log_score", "score_criterion", "coverage", "band_scale",
              "band_dims", "log10_kappa", "edge"):
        rec[k] = rec2[k] if k != "edge" else rec[k] + rec2[k]
    rec["kappa_at_floor"] = rec["kappa_at_floor"] or rec2["kappa_at_floor"]  # either pass
    if never:
        rec["log10_s_dof"] = rec2["log10_s_dof"]
    rec["n_evals"] += rec2["n_evals"]
    rec["seconds"] += rec2["seconds"]
    return np.asarray(rec2["noise_var"], dtype=float)


def _contain_spread(model, Ys, dt, a_cal, stats, rec, r, r_fit, res, mus, covs, never, loo, floor, max_iter, tol,
                    kw, data_var):
    """Step 5 of `fit_observation_model`; returns (r, mu_p, mus, covs) and records in ``rec``
    "spread_raised" (per raised DoF: [DoF, refit noise before, after, spread ratio before, after])
    and, when the restart was taken, "spread_restarted" (the DoFs restarted)."""
    D, K = model.n_dofs, len(Ys)
    N = model.n_basis
    top = np.asarray(model.cov_prior_target_, dtype=float)  # s = 1, the top of the noise search

    def spread(mus, covs, kappa):  # of the Sigma_w_predict_ these moments give (kappa chosen)
        Sigma = calib.shrunk(calib.scatter(mus, covs), model.cov_prior_target_, K, kappa)
        return [q[0] for q in prior_spread(model.basis_, Sigma, D, data_var)]

    def attempt(rec, r, r_fit, res, mus, covs, restart):
        first = {}
        ratios = spread(mus, covs, rec["prior_strength"])
        while True:
            wide = [d for d in range(D) if ratios[d] > PRIOR_SPREAD_WARN and r_fit[d] < top[d]]
            if not wide:
                break
            S0 = res.Sigma
            if restart:  # the wide DoFs' weights start again at the prior scale T, uncorrelated
                S0 = S0.copy()
                for d in wide:
                    b = slice(d * N, (d + 1) * N)
                    S0[b, :] = 0.0
                    S0[:, b] = 0.0
                    S0[b, b] = top[d] * np.eye(N)
            for d in wide:
                first.setdefault(d, (float(r_fit[d]), float(ratios[d])))
                r_fit[d] = min(r_fit[d] * SPREAD_STEP, top[d])
            res = learn.em_single(stats, res.mu, S0, r_fit, target_var=model.cov_prior_target_,
                                  kappa=model.cov_prior_, noise_fixed=r_fit, noise_floor=floor,
                                  max_iter=max_iter, tol=tol)
            mus, covs = calib.weight_moments(stats, res.mu, res.Sigma, r_fit)
            fm = fold_moments(model, stats, res.mu, res.Sigma, r_fit, r_fit, loo, floor, max_iter, tol)
            rec5 = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs, model.cov_prior_target_,
                                   a_cal, noise_fixed=r, kappa_fixed=None, profile_targets=True,
                                   fold_moments=fm, **kw)
            r = _take_kappa_pass(rec, rec5, never, "trace_spread")
            ratios = spread(mus, covs, rec["prior_strength"])
        rec["spread_raised"] = [[d, v0, float(r_fit[d]), q0, float(ratios[d])]
                                for d, (v0, q0) in sorted(first.items())]
        return rec, r, res, mus, covs, ratios

    start = (dict(rec), r, r_fit.copy(), res, mus, covs)
    rec1, r1, res1, mus1, covs1, ratios = attempt(rec, r, r_fit, res, mus, covs, False)
    stuck = [d for d in range(D) if ratios[d] > PRIOR_SPREAD_WARN]  # (a constant DoF's nan never is)
    if stuck:
        # the warm-started EM stayed wide at the top of the noise: from a start that wide, the EM
        # moves little where the data barely inform the weights; the whole step again, the wide
        # DoFs' weight blocks restarted at the prior scale at each raise
        rec0, r0, rf0, res0, m0, c0 = start
        rec2, r2, res2, mus2, covs2, ratios2 = attempt(rec0, r0, rf0, res0, m0, c0, True)
        if np.nanmax(ratios2) < np.nanmax(ratios):
            rec2["n_evals"] += rec1["n_evals"] - start[0]["n_evals"]
            rec2["seconds"] += rec1["seconds"] - start[0]["seconds"]
            rec2["spread_restarted"] = [d for d, *_ in rec2["spread_raised"]]
            rec.clear()
            rec.update(rec2)
            return r2, res2.mu, mus2, covs2
        rec1["n_evals"] += rec2["n_evals"] - start[0]["n_evals"]
        rec1["seconds"] += rec2["seconds"] - start[0]["seconds"]
    return r1, res1.mu, mus1, covs1


def _search_refit(model, Ys, dt, a_cal, stats, rec, r, r_fit, res, mus, covs, never, loo, floor, max_iter, tol, kw,
                  fold_fits):
    """Step 4b of `fit_observation_model` (``refit="search"``): the noise under which the weights
    are refitted, C r_fit on the observed DoFs for C in `calibrate.REFIT_MULTIPLES` (each an EM
    with the noise fixed there, warm-started at step 2's), and while the best is the largest tried
    and the evidence is complete, the next of `calibrate.REFIT_EXTEND` (a warning if its last is
    chosen), chosen by the held-out criterion of
    inference at the calibrated noise r (kappa searched at each C) scored on the held-out prefixes
    whose evidence is complete (all prefixes if none is). Then kappa again on all prefixes (step 3)
    for the chosen moments. Returns (r, r_fit, res, mus, covs); records "refit_search"."""
    obs = [d for d in range(model.n_dofs) if d not in never]
    kw_c = dict(kw, criterion="log" if kw["criterion"] == "log" else "mean", evidence="complete")
    tried = []
    multiples = list(calib.REFIT_MULTIPLES)
    extend = list(calib.REFIT_EXTEND)
    while multiples:
        C = multiples.pop(0)
        if C == 1.0:
            cand = (r_fit, res, mus, covs)
        else:
            rC = r_fit.copy()
            rC[obs] = C * r_fit[obs]
            resC = learn.em_single(stats, res.mu, res.Sigma, rC, target_var=model.cov_prior_target_,
                                   kappa=model.cov_prior_, noise_fixed=rC, noise_floor=floor, max_iter=max_iter,
                                   tol=tol)
            cand = (rC, resC, *calib.weight_moments(stats, resC.mu, resC.Sigma, rC))
        fm = fold_moments(model, stats, cand[1].mu, cand[1].Sigma, cand[0], cand[0], loo, floor, max_iter, tol,
                          warm=fold_fits)
        def score_pass():
            return calib.calibrate(Ys, dt, model.basis_, LinearPhase(), cand[2], cand[3], model.cov_prior_target_,
                                   a_cal, noise_fixed=r, kappa_fixed=model.cov_prior, profile_targets=True,
                                   fold_moments=fm, **kw_c)
        try:
            recC = score_pass()
        except calib.NoCompletePrefixError:  # every held-out prefix has a gap in its evidence
            kw_c["evidence"] = "all"
            recC = score_pass()
        rec["n_evals"] += recC["n_evals"]
        rec["seconds"] += recC["seconds"]
        tried.append((float(recC["score"]), C, float(recC["prior_strength"]), cand,
                      np.asarray(recC["score_per_fold"])))
        if (not multiples and extend and kw_c["evidence"] == "complete"
                and max(tried, key=lambda t: t[0]) is tried[-1]):
            # the best is the largest tried: one multiple further, on complete evidence only (scored
            # on gapped prefixes, the score can rise past 30x where the test's error diverges)
            multiples.append(extend.pop(0))
    best = max(range(len(tried)), key=lambda j: tried[j][0])  # the first (smallest C) of equal scores
    C = tried[best][1]
    rec["refit_search"] = {"multiples": [t[1] for t in tried], "score": [t[0] for t in tried],
                           "prior_strength": [t[2] for t in tried], "evidence": kw_c["evidence"], "chosen": C,
                           "criterion": kw_c["criterion"]}
    if calib.REFIT_EXTEND and C == calib.REFIT_EXTEND[-1]:
        # at the top: converged (the step from the multiple below gains less than the standard error
        # of its paired per-held-out-demo differences, a flat profile's limit as at kappa's floor),
        # or an edge, which warns
        d = tried[best][4] - tried[best - 1][4]
        conv = d.size >= 2 and float(np.mean(d)) < float(np.std(d, ddof=1)) / math.sqrt(d.size)
        rec["refit_search"]["top_converged"] = bool(conv)
        if not conv:
            warnings.warn(f"calibration chose the refit noise at the top of its search range, where its held-out "
                          f"score still rose: {C:g}x the calibrated noise (multiples tried "
                          f"{rec['refit_search']['multiples']}, held-out scores "
                          f"{np.array2string(np.array(rec['refit_search']['score']), precision=4)})",
                          calib.CalibrationWarning, stacklevel=5)
    if C == 1.0:
        return r, r_fit, res, mus, covs
    r_fit, res, mus, covs = tried[best][3]
    rec["refit_iter"] = int(res.n_iter)
    fm = fold_moments(model, stats, res.mu, res.Sigma, r_fit, r_fit, loo, floor, max_iter, tol, warm=fold_fits)
    rec5 = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs, model.cov_prior_target_, a_cal,
                           noise_fixed=r, kappa_fixed=model.cov_prior, profile_targets=True, fold_moments=fm, **kw)
    r = _take_kappa_pass(rec, rec5, never, "trace_refit_search")
    return r, r_fit, res, mus, covs


def _phase_stats(basis, phase, alphas, Ys, dt):
    """Each demo's statistics at its posterior-mean phase (the MultiPhase EM mixes over samples)."""
    return [learn.demo_stats(basis(phase.z(a, Y.shape[0], dt)[0]), Y) for a, Y in zip(alphas, Ys)]


class DeferredScatter:
    """The E-step moment S (eq. 10) of a fitted EM (mu_w_, Sigma_w_, noise_var_), computed when
    called: a fit that does not calibrate keeps one so that ``predict(prior_strength=kappa)`` can
    form Sigma(kappa), without costing the fit an E-step (a plain object, so the model pickles)."""

    def __init__(self, model, Ys, dt, stats):
        self.mu, self.Sigma, self.noise = model.mu_w_, model.Sigma_w_, model.noise_var_
        if isinstance(model.phase_, LinearPhase):
            self.stats, self.demo_phases = stats, None
        else:
            self.stats, self.demo_phases = None, (model.basis_, model.phase_, model.alphas_, list(Ys), dt)

    def __call__(self):
        stats = self.stats if self.stats is not None else _phase_stats(*self.demo_phases)
        return calib.scatter(*calib.weight_moments(stats, self.mu, self.Sigma, self.noise))


def fit_observation_model(model, Ys, dt, stats, on, dims, fractions, target_dims, rounds, search, max_folds, *, floor,
               loo="shared", max_iter,
               tol, criterion="log", n_grid=calib.N_GRID, spread="contain", data_var=None,
               refit="search") -> None:
    """Set the observation model of inference (see `fit`'s ``calibrate``). ``data_var``: each DoF's
    variance over all demo rows (computed when not given), the scale of step 5's spread check.

    1. `calibrate.calibrate` chooses the noise r and kappa on the EM's per-demo moments;
    2. when r was chosen (not fixed by the user), the weight distribution is refitted with the
       noise fixed at r: the EM of eq. (7)-(10) (`learn.em_single`, warm-started at the EM's
       result, on each demo's statistics at its phase) then attributes what the predictive
       noise covers (detail outside the basis' span, within-demo speed variation) to noise
       rather than to Sigma_w, exactly as a model fitted with ``noise_var=r`` does. A target DoF
       that is never observed (outside ``dims``) keeps the EM's noise in this refit: its
       calibrated noise is the spread of its prediction given the observed DoFs, not noise on
       its demonstrations;
    3. kappa is chosen again, with r fixed (the never-observed DoFs' noise chosen again), on
       the refitted moments;
    4. under ``criterion="split"``, when both were searched: r again by the log score at that
       kappa, on the same moments; if r moved, kappa again by the mean's criterion at the new r
       (step 3 without a refit), which also sets the band factor at the final values.
    4b. under ``refit="search"`` (`ProMP.fit`'s default): the refit's noise is chosen among C r_fit
       (`_search_refit`), then kappa again for it (step 3 without the search).
    5. under ``spread="contain"`` (the default), when r and kappa were chosen (with the caller's
       ``cov_prior``, Sigma_w_predict_ is the EM's and no refit changes it): while the weight prior of
       inference is wide on some DoF (`prior_spread` over PRIOR_SPREAD_WARN times its variance in
       the demos), the noise under which step 2 refits that DoF is raised by half a decade
       (`SPREAD_STEP`, at most to its scale v_d, the top of the noise search) and step 2 repeated
       at it, warm-started, then step 3 (kappa, and the never-observed DoFs' noise, on the new
       moments). The noise r of inference stays the calibrated one. If a DoF is still wide with its
       noise at the top (from a start that wide the EM moves little where the data barely inform the
       weights), step 5 runs again from step 2's result with the wide DoFs' weight blocks restarted
       at the prior scale T (uncorrelated) at each raise, and is kept if its widest spread is smaller
       ("spread_restarted" in the record). The criterion is blind there: a
       prior wide where most demos' gaps overlap is wide where the held-out demos have no rows to
       score. ``spread="warn"`` leaves the choice of steps 1-4 (`ProMP.fit` warns either way when
       the prior stays wide).
    `mu_w_predict_`, `Sigma_w_predict_` and `weight_scatter_` are those of the last step.
    """
    model.predict_noise_var_ = model.noise_var_.copy()
    model.predict_var_scale_ = np.ones(model.n_dofs)
    model.mu_w_predict_ = model.mu_w_
    model.Sigma_w_predict_ = model.Sigma_w_
    model.prior_strength_ = None
    model.weight_scatter_ = None
    model.calibration_ = None
    model.phase_sampling_ = "prior" if model.phase_sampling == "auto" else model.phase_sampling
    todo = model.noise_var is None or model.cov_prior is None
    if not on or not todo:
        model.weight_scatter_ = DeferredScatter(model, Ys, dt, stats)
        return
    dims = None if dims is None else list(check_dims(dims, model.n_dofs, "calibrate_dims"))
    if target_dims is not None:
        target_dims = list(check_dims(target_dims, model.n_dofs, "calibrate_target_dims"))
    if len(Ys) < 3:
        warnings.warn(f"calibration needs >= 3 demos (leave-one-demo-out), got {len(Ys)}: inference "
                      "uses the EM's noise_var_ and Sigma_w_ (as calibrate=False)",
                      calib.CalibrationWarning, stacklevel=4)
        model.weight_scatter_ = DeferredScatter(model, Ys, dt, stats)
        return
    if not isinstance(model.phase_, LinearPhase):
        stats = _phase_stats(model.basis_, model.phase_, model.alphas_, Ys, dt)
    mus, covs = calib.weight_moments(stats, model.mu_w_, model.Sigma_w_, model.noise_var_)
    if isinstance(model.phase_, LinearPhase):
        a_cal = model.alphas_
    else:  # the grid is one-dimensional: each demo's mean rate stands for its phase
        a_cal = np.array([[1.0 / d] for d in model.durations_])
    a_floor = (1e-3 * float(np.mean(np.abs(a_cal)))) ** 2
    kw = dict(alpha_floor=a_floor, a_min=1.0 / model.max_duration_, dims=dims, fractions=fractions,
              target_dims=target_dims, grid_rounds=rounds, search=search, max_folds=max_folds,
              setup={}, criterion=criterion, n_grid=n_grid)  # the held-out grids and their statistics, shared by all passes
    fold_fits: dict = {}
    fm = fold_moments(model, stats, model.mu_w_, model.Sigma_w_, model.noise_var_, model.noise_var, loo, floor,
                            max_iter, tol, record=fold_fits)
    rec = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs, model.cov_prior_target_, a_cal,
                          noise_fixed=model.noise_var, kappa_fixed=model.cov_prior, fold_moments=fm, **kw)
    r = np.asarray(rec["noise_var"], dtype=float)
    mu_p = model.mu_w_
    if model.noise_var is None:  # 2. the weight distribution under the predictive noise
        r_fit = r.copy()
        never = list(rec.get("profiled_dims") or ())
        r_fit[never] = model.noise_var_[never]
        res = learn.em_single(stats, model.mu_w_, model.Sigma_w_, r_fit, target_var=model.cov_prior_target_,
                              kappa=model.cov_prior_, noise_fixed=r_fit, noise_floor=floor,
                              max_iter=max_iter, tol=tol)
        mu_p = res.mu
        mus, covs = calib.weight_moments(stats, res.mu, res.Sigma, r_fit)
        rec["refit_iter"] = int(res.n_iter)
        if model.cov_prior is None or never:  # 3. kappa (and the never-observed noise) again
            fm = fold_moments(model, stats, res.mu, res.Sigma, r_fit, r_fit, loo, floor, max_iter, tol,
                                    warm=fold_fits)
            rec2 = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs, model.cov_prior_target_,
                                   a_cal, noise_fixed=r, kappa_fixed=model.cov_prior, profile_targets=True,
                                   fold_moments=fm,
                                   kappa_start=rec["prior_strength"] if search == "climb" else None, **kw)
            r = _take_kappa_pass(rec, rec2, never, "trace_refit")
            if criterion == "split" and model.cov_prior is None:
                # 4. the noise again by the log score at the chosen kappa, then kappa at that noise
                rec3 = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs, model.cov_prior_target_,
                                       a_cal, noise_fixed=None, kappa_fixed=rec["prior_strength"], fold_moments=fm,
                                       **dict(kw, criterion="log"))
                rec["trace_noise_at_kappa"] = rec3["trace"]
                rec["n_evals"] += rec3["n_evals"]
                rec["seconds"] += rec3["seconds"]
                rec["edge"] = rec["edge"] + rec3["edge"]
                r3 = np.asarray(rec3["noise_var"], dtype=float)
                obs = [d for d in range(model.n_dofs) if d not in never]
                rec["noise_moved"] = not np.array_equal(r3[obs], r[obs])
                if rec["noise_moved"]:
                    r3[never] = r[never]
                    rec4 = calib.calibrate(Ys, dt, model.basis_, LinearPhase(), mus, covs,
                                           model.cov_prior_target_, a_cal, noise_fixed=r3, kappa_fixed=None,
                                           profile_targets=True, fold_moments=fm,
                                           kappa_start=rec["prior_strength"] if search == "climb" else None, **kw)
                    r = _take_kappa_pass(rec, rec4, never, "trace_kappa_at_noise")
                    rec["log10_s"] = rec3["log10_s"]
                    if not never:
                        rec["log10_s_dof"] = rec3["log10_s_dof"]
        if refit == "search":  # 4b. the refit noise: multiples of r_fit, chosen on complete-evidence prefixes
            r, r_fit, res, mus, covs = _search_refit(model, Ys, dt, a_cal, stats, rec, r, r_fit, res, mus, covs,
                                                     never, loo, floor, max_iter, tol, kw, fold_fits)
            mu_p = res.mu
        if spread == "contain" and model.cov_prior is None:  # 5. a prior wider than the demos: raise, refit
            r, mu_p, mus, covs = _contain_spread(model, Ys, dt, a_cal, stats, rec, r, r_fit.copy(), res, mus, covs,
                                                 never, loo, floor, max_iter, tol, kw,
                                                 np.nanvar(np.concatenate(Ys), axis=0) if data_var is None else data_var)
    model.weight_scatter_ = calib.scatter(mus, covs)
    model.mu_w_predict_ = np.asarray(mu_p, dtype=float)
    model.predict_noise_var_ = r
    model.predict_var_scale_[list(rec["band_dims"])] = float(rec["band_scale"])
    if model.cov_prior is None:
        model.prior_strength_ = float(rec["prior_strength"])
        model.Sigma_w_predict_ = calib.shrunk(model.weight_scatter_, model.cov_prior_target_, len(Ys),
                                             model.prior_strength_)
    rec["noise_var"] = [float(v) for v in r]
    model.calibration_ = rec
    if model.phase_sampling == "auto":
        model.phase_sampling_ = "grid"
