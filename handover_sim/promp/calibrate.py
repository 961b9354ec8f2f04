"""The observation model used for inference, learned from the training demos alone.

Why
---
Inference (eq. 19-26) scores a phase alpha_j by p(D | alpha_j) = N(D; Psi_j mu_w, R + Psi_j Sigma_w
Psi_j^T) (eq. 20-22). The EM (eq. 7-10) fits R = diag(sigma_d^2) as the *within-demo* residual after
each demo's own weights are fitted, and Sigma_w as the spread of those weights. A movement that is not
one of the training demos departs from the span of Sigma_w by far more than that residual, so with the
EM's values p(D | alpha) is far too sharp and the posterior falls on whichever phase fits the wrong
details. What inference needs is the *predictive* observation model of a new movement; this module
learns it from the training demos by cross-validation. The search is here; what it evaluates
for one candidate (the held-out demos and prefixes, their predictions and the scores) is
`handover_sim.promp.scorer.HeldOutScorer`, on the numerics of `handover_sim.promp.heldout` (the
phase grid, the factorised held-out posteriors and predictive moments).

The family (two kinds of parameters)
------------------------------------
- noise: r_d = s_d v_d per DoF d, with v_d the mean per-weight variance of DoF d in the initial
  least-squares fit (`ProMP.cov_prior_target_`, the DoF's own scale, so that DoFs in different units
  get comparable factors s_d);
- prior strength kappa >= 0 of Sigma_w: Sigma(kappa) = (K S + kappa T) / (K + kappa), the MAP M-step
  of eq. (10) under the inverse-Wishart-type prior of `learn` (T = block-diag(v_d I_N)) applied to
  the moments of the EM's final E-step (eq. 7-8), S = 1/K sum_i [(mu_i - mu)(mu_i - mu)^T + Sigma_i].
  Changing kappa needs no new EM: it is one M-step on moments already computed.

The criterion: leave-one-demo-out predictive log likelihood of the unobserved rest
---------------------------------------------------------------------------------
For each held-out demo i (all of them, or `MAX_FOLDS` evenly chosen when there are more) and each
observed fraction f (the paper's protocol observes a fraction of the movement), the rows k < m_if =
round(f T_i) of the observed DoFs O are the evidence and everything else of the demo is predicted:

    L_if = log p(Y_i | Y_i^obs)
         = log sum_j p(Y_i | alpha_j) p(alpha_j) - log sum_j p(Y_i^obs | alpha_j) p(alpha_j)

with p(. | alpha_j) of eq. (20)-(22) (information form, as `learn.e_step`) under the leave-one-out
prior N(mu_{-i}, Sigma_{-i}(kappa)) (the E-step moments of the other K - 1 demos) and the
leave-one-out phase prior N(mean, var) of the other demos' alpha (eq. 1), integrated on the evenly
spaced grid `phase_grid` (quadrature of eq. 19-20: the phase posterior and the evidence of the
prediction, marginalised over the phase, exactly as `ProMP.predict` does). The chosen values maximise
sum_{i,f} L_if, the log likelihood of held-out data: a proper scoring rule, so it rewards a
predictive distribution that is both accurate and calibrated (neither too sharp nor too wide).
Only the entries of the target DoFs (`target_dims`, default all) count: an application that
observes some DoFs (`dims`, e.g. a person's wrist) to predict others (a robot's) scores the others.
Grid points outside 1 - PRUNE of the phase posterior's mass are left out of the moments (eq.
23-24), which changes them by less than PRUNE relative.

Never-observed target DoFs
--------------------------
A target DoF outside `dims` never enters the phase posterior or the conditioning (eq. 12-22): its
noise r_d only adds to its own predicted variance (eq. 26), and the score is a sum of separate
terms in it. Given the observed DoFs' noise and kappa, each such r_d = 10^l v_d is therefore chosen
on its own entries over `PROFILE_DECADES` (quarter decades; by the log score, or under
``criterion="mean"`` for the band's coverage, below); the search below runs over the
observed DoFs' noise and kappa with these r_d chosen inside every evaluation. A choice at the
grid's floor means the predicted band needs no noise at all (recorded as ``noise_at_floor``, no
warning); at its top it warns. With few demos and many weights the conditional covariance of the
never-observed DoFs given the observed ones is the part the demos determine least, which is what
r_d makes up for.

The criterion for an application that uses the mean (``criterion="mean"``)
-----------------------------------------------------------------------
The log score rewards a predictive distribution for its mean and its spread together. When the
application acts on the predicted mean of DoFs it never observes (a robot tracking the mean of its
joints predicted from a person's wrist), the two can pull apart: a larger noise of the observed
DoFs widens the phase posterior, so the moment-matched mixture (eq. 23-24) grows a spread over
time that covers the mean's errors better, and the log score prefers it although the mean itself
is worse. With ``criterion="mean"`` the searched values (the observed DoFs' noise and
kappa) maximise instead

    M = - sum_{i,f} n_if log MSE_if,   MSE_if = 1/n_if sum_{k, d in targets} (y_ikd - E[y_ikd | Y_i^obs])^2 / v_d

per predicted value, with n_if the predicted values of held-out prefix (i, f): the held-out squared
error of the predicted mean (eq. 23) in units of each target DoF's scale v_d, scored per prefix as
the Gaussian log score of its errors under one error variance per prefix, profiled out (up to
constants). The mean is the best point forecast under it, as under the plain sum of squared errors,
but the prefixes count by their relative errors: those errors shrink by orders of magnitude from an
early prefix (the whole remaining movement, whose timing is still open) to a late one (the final
approach), so a plain sum is decided by the early prefixes and by which of them flip to another
mode of the phase posterior, and a large observed-DoF noise that hedges those wins although it
blurs every late prediction (the handover: a wrist noise of 3-100 mm chosen on some folds, and the
grasp pose predicted 1-2 cm off). The
never-observed target DoFs' noise moves no mean and sets only their band: each is the smallest of
`PROFILE_DECADES` whose +-2 sd band (eq. 24 plus r_d) holds `BAND_COVERAGE` (the Gaussian's
95.45 %) of its held-out entries, a band calibrated to its nominal coverage. Target DoFs that are
also observed have no noise of their own to widen their band: under "mean" they get a band
factor (below). Either way the record carries the held-out coverage of the chosen values
("coverage").

The default of `ProMP.fit`: noise by the log score, kappa by the mean (``criterion="split"``)
---------------------------------------------------------------------------------------------
The two quantities do different work. The noise r sets how sharply p(D | alpha) (eq. 20-22) ranks
the phases and how much the weights' posterior trusts each observation (eq. 12-13): a quantity of
the predictive observation model, which the log score (a proper scoring rule) chooses. kappa
regularises Sigma_w, the sample covariance of K demos' weights (rank <= K - 1 in its spread): in
the conditioning of the unobserved weights on the observed ones (eq. 12-13 and the Gaussian
conditioning of `heldout.kept_moments`) it acts as a ridge on a regression fitted to K demos, so it moves
the predicted mean most. The log score also prefers a larger kappa for its spread: the added
isotropic variance widens every prediction and covers the held-out prefixes whose phase
posterior flips to another mode (a few prefixes with errors 10-100 times the rest). With
``criterion="split"`` the first pass of `ProMP.fit` chooses r and kappa by the log score, as
"log"; after the refit under r, kappa alone is chosen again by the mean's criterion M above (the
second pass, r fixed). The noise and kappa trade off in the log score (both widen the predictive
distribution, one in observation space, one in weight space), so the first pass's noise is the
best one at the log score's kappa, not at the mean's, which is usually orders of magnitude
smaller: a third pass chooses r again by the log score at the second pass's kappa (on the same
refitted moments), and when r moved a fourth chooses kappa again by M at the new r (which also
sets the band factor below at the final values; `fit_observation_model`, step 4). On the
synthetic proxy of `scripts/calib_proxy.py` (``--criteria log`` prints the first pass's noise
beside the default's) it moves by half a decade to 1.5 decades on 13 of 17 seeds, up on 9. A
never-observed target DoF's noise is chosen by the log score.

The band of the observed DoFs (``criterion`` "split" or "mean")
----------------------------------------------------------------
kappa chosen by the mean's error no longer sets the band, and the observed target DoFs have no
noise of their own to widen it. Their predicted variance V (eq. 24 with r_d) is multiplied by one
factor c (`ProMP.predict_var_scale_`, the record's "band_scale"), the one that maximises the
held-out log score of their entries given the predictions: c = mean_{i,f,k,d} e_ikd^2 / V_ikd,
the mean ratio of squared error to predicted variance (`band_factor`). The noise and kappa stay
those of the search: c only rescales the band, and it is 1 when both were chosen by the log
score. The factor is applied only when inference uses the calibrated values (a caller's own
``noise_var`` or ``prior_strength`` predicts without it).

The phase grid
--------------
Each held-out demo's phase is integrated on `N_GRID` = 50 evenly spaced points (`phase_grid`),
the design and size of `ProMP.predict`'s default (``n_samples=50``, grid sampling): a coarser
grid than the application's makes the held-out predictions worse than the application's (the
phase posterior falls on the nearest point), and the search then chooses a noise that covers
that quantisation, with a band that overcovers the application's predictions (on the proxy:
`scripts/calib_proxy.py --grid 24`, README). `ProMP.fit(calibrate_grid=)` sets it; the handover's
policy, which samples 15-20 phases and refines them, passes 24.

Sharp phase posteriors: grid refinement
---------------------------------------
With `grid_rounds` R > 0 (an application that refines its phase samples, ``predict(refine=R)``),
a prefix whose posterior mass lies on fewer than 3 grid points is integrated again on `n_grid`
points spanning those points plus one spacing either side, at most R times. Without it, a
sharp posterior falls on the nearest grid point, off the true phase by up to half a spacing,
and the score prefers a noise large enough to spread the posterior over the grid (for the
handover: a wrist noise of 10 cm instead of a few mm), an artefact of the quadrature.

Leave-one-out priors
--------------------
By default (``ProMP.fit(calibrate_loo="shared")``) the moments behind the held-out priors come
from the EM on all demos, the held-out demo's own moments removed; its influence on the other
demos' posteriors (through the shared mu_w, Sigma_w of that EM) is not, so the criterion is
optimistic (the module's tests measure it). ``calibrate_loo="exact"`` repeats the fit's EM on the K - 1 other demos for every
held-out demo (`fold_moments`; K EMs, each with its own prior scale T), ``calibrate_loo=n`` runs n
EM iterations on them warm-started at the shared EM.

Cost
----
The phase grids and the sufficient statistics of every held-out prefix are computed once and
shared by all of `ProMP.fit`'s passes; the parts of eq. (21)-(22) that depend on the held-out prior's
mean only once per pass. An evaluation factorises the weights' posterior precision of every
prefix at every grid point (eq. 12), built in chunks: the Cholesky factor of the precision bordered by
the data vector gives the log-determinant and the quadratic form of eq. (22) at once
(`heldout.posteriors`); the target moments (eq. 23-26) need the factors' triangular inverses at the kept
grid points only (`heldout.kept_moments`). A candidate scored by the mean's criterion needs the
predicted mean alone: two triangular solves per kept point (`heldout.kept_mean`), without the
variance's L^-1 J^T, which with many predicted DoFs is most of an evaluation (a handover fold, 13
DoFs predicted from 3: its calibration takes about half the time); the chosen candidate's variance
is computed once, for its never-observed DoFs' noise, band factor and coverage. What remains is
that factorisation (prefixes x grid points small Cholesky factorisations per evaluation) and,
under the log score with many DoFs predicted, the target moments at the kept points. An
eigendecomposition per kappa, which would give the evidence for every noise factor of a sweep at
that kappa, costs more than the factorisations it saves at these sizes (numpy's eigh is some 15-25x
its Cholesky on 40-60 rows), and most evaluations are at a new kappa or a new per-DoF noise.

Search
------
1. coordinate searches over decades of s (shared by the DoFs, 1e-7..1) at kappa = 1 (the EM's),
   of kappa (1e-6..1e2) at the best s, and of s again at the best kappa; ``search="sweep"`` (the
   default): every decade; ``search="climb"``: from the current value, decade steps in each
   direction while the score rises (fewer evaluations, but it stops at a local optimum of a
   profile with two modes, which the noise profile can have);
2. half-decade refinement of s, then of kappa;
3. per-DoF factors: coordinate ascent on log10 s_d in half-decade steps (one pass with
   ``search="climb"``, two with ``"sweep"``, |step| <= 2
   decades from the shared value); a step is taken only if it raises the score by more than the
   standard error of its per-held-out-demo differences (the one-standard-error rule: D - 1 more
   free values must earn their place, else the shared factor stands).
A choice on the edge of range 1 raises `CalibrationWarning` naming the values, except kappa at its
lowest decade when the criterion has converged there (the step down from the next decade gains
less than the criterion's standard error over the held-out demos): Sigma(kappa) tends to the
moments S as kappa -> 0, so that is the limit of no prior, not an edge of the search (recorded as
``kappa_at_floor``).

The refit (`ProMP.fit`, after this search)
------------------------------------------
With the EM's residual noise, Sigma_w carries the demos' detail outside the movement's common
shape. Once the noise r is chosen, `ProMP.fit` reruns the EM of eq. (7)-(10) with the noise fixed
at r (warm start at the EM's result, each demo's statistics at its phase: linear-phase cost, also
for MultiPhase models), so that this detail is counted as noise; then it chooses kappa again on the
refitted moments (the kappa sweep and its refinement only, r fixed; with ``search="climb"`` from
the first kappa; never-observed DoFs' noise chosen again). A never-observed target DoF keeps the
EM's noise in the refit: its calibrated noise is its prediction's spread given the observed DoFs,
not noise on its demonstrations. Inference uses the refitted
mean `mu_w_predict_` and Sigma(kappa) of the refitted moments. A quantity the user
fixed (`noise_var` or `cov_prior` given to `ProMP`) is not searched.

The refit noise (``ProMP.fit(calibrate_refit="search")``, the default)
----------------------------------------------------------------------
The refit above fixes the EM's noise at the noise of inference r. A larger refit noise C r puts more
of the demos' detail into noise and less into Sigma_w (eq. 7-10 with sigma_d^2 fixed), which
predicts a smoother mean; inference still assumes r (eq. 20-22). With ``calibrate_refit="search"``,
C is chosen among `REFIT_MULTIPLES` (1, 3, 10, 30; each an EM at C r warm-started at the refit at r,
kappa searched at each) by the held-out criterion of inference at r, the mean's under "split" and
"mean"; while the best so far is the largest tried, the next of `REFIT_EXTEND` (100, 300, 1000) is
tried too, so the search ends one multiple past the first that scores below a smaller one (on a
score with one peak, the grid's maximum), and choosing 1000x, its top, warns (`CalibrationWarning`,
with the scores). Its bottom, 1x, is the refit at the noise of inference itself and does not warn.
Scored on every held-out prefix, the criterion prefers C = 1 on training demos with gaps where the
test movements, which have none, prefer a larger C (`scripts/calib_proxy.py
--refit-multiples`, README); the prefixes whose evidence holds a gap are the ones that disagree. So
the search scores only the held-out prefixes whose evidence is complete (``evidence="complete"``;
held-out demos without one are left out, and all prefixes are scored if none is left; in that
fallback the search stays within `REFIT_MULTIPLES`: on LASA's Line with 180-step gaps, fold 4,
where every held-out prefix is gapped, the gapped score rises to 300x while the held-out
movement's RMSE goes from 0.29 at 30x to 12, `tests/test_lasa.py`). kappa is
then chosen again on all prefixes for the chosen moments, as in the refit above.
``calibrate_refit="calibrated"`` keeps the refit at r (the default before; the handover's policy
uses it, `handover_sim.policy.model.CALIBRATION_REFIT`).

Fewer than 3 demos: `TooFewDemosError` (leave-one-out needs >= 2 demos for each held-out prior);
`ProMP.fit` catches it and falls back, with a `CalibrationWarning`, to the EM's values.
"""

from __future__ import annotations

import math
import time
import warnings

import numpy as np

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.promp._threads import single_blas_thread
from handover_sim.promp.heldout import (  # the evaluation's numerics, re-exported
    band_factor, phase_grid, prefix_log_mse, scatter, shrunk, weight_moments)
from handover_sim.promp.scorer import (  # the held-out score of a candidate; constants re-exported
    BAND_COVERAGE, MAX_ROWS, PRED_CACHE, PROFILE_DECADES, PRUNE, REFINE_CACHE, HeldOutScorer, NoCompletePrefixError)

__all__ = ["CalibrationWarning", "TooFewDemosError", "NoCompletePrefixError", "phase_grid", "weight_moments",
           "scatter", "shrunk", "prefix_log_mse", "band_factor", "calibrate", "MAX_FOLDS", "N_GRID", "CRITERIA",
           "EVIDENCE", "REFIT_MULTIPLES", "REFIT_EXTEND", "BAND_COVERAGE", "MAX_ROWS", "PROFILE_DECADES", "PRUNE",
           "REFINE_CACHE", "PRED_CACHE"]

CRITERIA = ("log", "mean", "split")
EVIDENCE = ("all", "complete")  # the held-out prefixes scored (`calibrate`'s ``evidence``)
REFIT_MULTIPLES = (1.0, 3.0, 10.0, 30.0)  # refit noise / calibrated noise, ProMP.fit(calibrate_refit="search")
REFIT_EXTEND = (100.0, 300.0, 1000.0)  # tried in turn while the best multiple is the largest tried
MAX_FOLDS = 20  # held-out demos evaluated (evenly spaced) when there are more demos
N_GRID = 50  # phase grid points per held-out demo: `ProMP.predict`'s default n_samples (its grid design)
S_DECADES = np.arange(-7.0, 0.5, 1.0)  # log10 s, noise in units of v_d
KAPPA_DECADES = np.arange(-6.0, 2.5, 1.0)  # log10 kappa, pseudo-demos


class CalibrationWarning(RuntimeWarning):
    """Calibration chose a value at the edge of its search range, or could not run."""


class TooFewDemosError(InvalidInputError):
    """Leave-one-demo-out calibration needs at least 3 demos."""


@single_blas_thread  # small matrices: one BLAS thread is faster, whatever the user's setting
def calibrate(demos, dt, basis, phase, mus, covs, target_var, alphas, *, alpha_floor, a_min,
              dims=None, target_dims=None, fractions=(0.3, 0.5, 0.7), noise_fixed=None, kappa_fixed=None,
              profile_targets: bool = False, n_grid: int = N_GRID, max_folds: int = MAX_FOLDS,
              grid_rounds: int = 0, search: str = "sweep", kappa_start=None, fold_moments=None,
              setup=None, criterion: str = "log", evidence: str = "all") -> dict:
    """Choose the inference noise r (D,) and the prior strength kappa by leave-one-demo-out.

    Parameters
    ----------
    demos : list of (T_i, D) arrays at step dt (NaN = unobserved)
    dt : float, step (s)
    basis, phase : the model's basis and phase (LinearPhase: the grid is one-dimensional)
    mus, covs : (K, D N), (K, D N, D N) per-demo weight posteriors of the EM's last E-step
    target_var : (D,) v_d, the prior's per-DoF scale (and the noise unit)
    alphas : (K, 1) the demos' phase parameters (eq. 1)
    alpha_floor : float, variance added to the leave-one-out phase variance (as the model's)
    a_min : float, smallest alpha (1 / longest allowed duration)
    dims : observed DoFs of the held-out prefixes (default all)
    target_dims : DoFs whose unobserved rest is scored (default all); a target DoF outside ``dims``
        is never observed, so its noise only widens its own prediction: it is chosen per DoF on its
        own entries (the score is separable in it), see the module docstring
    fractions : observed fractions of each held-out demo, each in (0, 1): one tuple for every demo,
        or a list of K tuples (demo i's own fractions)
    noise_fixed : (D,) or None, use this noise (do not search it)
    kappa_fixed : float or None, use this kappa (do not search it)
    profile_targets : bool, with ``noise_fixed``: still choose the noise of the target DoFs outside
        ``dims`` (`ProMP.fit`'s second and fourth passes, after the refit)
    search : "sweep" (every decade of each range in stage 1, two passes of per-DoF steps) or
        "climb" (from the start value, decade steps while the score rises; one per-DoF pass)
    kappa_start : float or None, where the kappa search starts (default 1, the EM's)
    grid_rounds : int, at most this many rounds of grid refinement per held-out prefix (default 0,
        as `ProMP.predict` with ``refine=0``): while the posterior mass (all but PRUNE) lies on
        fewer than 3 grid points, the phase is integrated again on ``n_grid`` points spanning
        those points plus one spacing on either side (the quadrature of an application that
        refines its phase samples, ``predict(refine=R)``)
    fold_moments : callable or None, ``fold_moments(i, rest)`` -> (mean (D N,), S (D N, D N)[, T
        (D,)]): the weight moments of the demos ``rest`` (all but the held-out demo i) behind its
        prior N(mean, Sigma(kappa)) of K - 1 pseudo-demos (with the prior's per-DoF scale T,
        default ``target_var``); None: those of ``mus``, ``covs`` without demo i
    setup : dict or None, a cache of the held-out demos' phase grids and grid statistics, shared
        by calls on the same demos, alphas, basis, ``dims`` and ``target_dims`` (`ProMP.fit`'s two
        passes); they depend on none of the moments
    evidence : "all" (default) or "complete": with "complete", only the held-out prefixes whose
        evidence (rows < m_if of the observed DoFs) has no missing entry are scored, and held-out
        demos with none are left out (`NoCompletePrefixError` if no prefix is left); the choice of
        the refit noise (`ProMP.fit(calibrate_refit="search")`), see "The refit noise" above
    criterion : "log" (default here), "mean" or "split": what the searched values (the observed
        DoFs' noise and kappa) maximise: the Gaussian log score of the target entries, or the log
        score of their errors from the predicted mean with one error variance per held-out prefix
        (see "The criterion for an application that uses the mean" in the module docstring);
        "split": kappa by "mean" when ``noise_fixed`` is given, else both by "log" (`ProMP.fit`'s
        default, see "The default of `ProMP.fit`"); the never-observed target DoFs' noise is
        chosen by the log score, or with "mean" for the band's nominal held-out coverage

    Returns
    -------
    dict with "noise_var" (D,), "prior_strength" (float), "score" (nats per predicted value),
    "n_evals" (predictions of all held-out prefixes), "seconds", "folds", "fractions", "dims",
    "target_dims", "log10_s", "log10_s_dof", "log10_kappa", "edge", "criterion", "coverage" (the
    share of held-out target entries inside the chosen values' +-2 sd band); with
    ``criterion="mean"`` "score" is minus the mean squared error per predicted value (units of
    v_d) and "log_score" the log score of the chosen values ("score_criterion": the criterion
    of the last search stage, whose value "score" is); "band_scale" (float) the factor on the
    predicted variance of the DoFs "band_dims" (the observed target DoFs; none under "log").
    """
    K = len(demos)
    if K < 3:
        raise TooFewDemosError(f"leave-one-demo-out calibration needs >= 3 demos, got {K}")
    return _calibrate(demos, dt, basis, phase, mus, covs, target_var, alphas, alpha_floor=alpha_floor,
                      a_min=a_min, dims=dims, target_dims=target_dims, fractions=fractions,
                      noise_fixed=noise_fixed, kappa_fixed=kappa_fixed, profile_targets=profile_targets,
                      n_grid=n_grid, max_folds=max_folds, grid_rounds=int(grid_rounds), search=search,
                      kappa_start=kappa_start, fold_moments=fold_moments, setup=setup, criterion=criterion,
                      evidence=evidence)


def _fractions_of(fractions, K):
    """K tuples of observed fractions (one per demo) from a shared tuple or a per-demo list."""
    try:
        per_demo = len(fractions) > 0 and all(np.ndim(f) == 1 for f in fractions)
        out = [tuple(float(x) for x in f) for f in fractions] if per_demo else [tuple(float(x) for x in fractions)] * K
    except (TypeError, ValueError):
        raise InvalidInputError(f"calibration fractions must be floats in (0, 1) or K tuples of them, got {fractions!r}")
    if len(out) != K or any(not f or any(not (0.0 < x < 1.0) for x in f) for f in out):
        raise InvalidInputError(f"calibration fractions must lie in (0, 1), one tuple or {K} (one per demo), "
                                f"got {fractions!r}")
    return out


def _calibrate(demos, dt, basis, phase, mus, covs, target_var, alphas, *, alpha_floor, a_min, dims,
               target_dims, fractions, noise_fixed, kappa_fixed, profile_targets, n_grid, max_folds,
               grid_rounds, search, kappa_start, fold_moments, setup, criterion, evidence="all") -> dict:
    if search not in ("sweep", "climb"):
        raise UnknownNameError("calibration search", search, ("sweep", "climb"))
    if criterion not in CRITERIA:
        raise UnknownNameError("calibration criterion", criterion, CRITERIA)
    if evidence not in EVIDENCE:
        raise UnknownNameError("calibration evidence", evidence, EVIDENCE)
    t0 = time.perf_counter()
    K = len(demos)
    D = demos[0].shape[1]
    dims = tuple(range(D)) if dims is None else tuple(int(d) for d in dims)
    tdims = tuple(range(D)) if target_dims is None else tuple(sorted({int(d) for d in target_dims}))
    if not tdims or any(not 0 <= d < D for d in tdims):
        raise InvalidInputError(f"calibration target_dims must be DoFs in [0, {D}), got {target_dims!r}")
    # target DoFs never observed: their noise only adds to their predicted variance (eq. 26)
    prof = tuple(d for d in tdims if d not in dims) if (noise_fixed is None or profile_targets) else ()
    fr_of = _fractions_of(fractions, K)
    scorer = HeldOutScorer(demos, dt, basis, phase, mus, covs, target_var, alphas, alpha_floor=alpha_floor,
                           a_min=a_min, dims=dims, tdims=tdims, fr_of=fr_of, prof=prof, n_grid=n_grid,
                           max_folds=max_folds, grid_rounds=grid_rounds, fold_moments=fold_moments, setup=setup,
                           evidence=evidence, fractions=fractions, criterion=criterion)
    obs_cols, nT, v = scorer.obs_cols, scorer.nT, scorer.v

    def band_scale(pred, nt):
        """`band_factor` of the observed target DoFs; 1 when no searched value was chosen by the
        mean's criterion, or without such DoFs."""
        if "mean" not in crit_of.values() or not obs_cols:
            return 1.0
        return band_factor(pred, obs_cols, nt)

    def noise_of(ls, fac):
        noise = noise_fixed.copy() if noise_fixed is not None else v * 10.0 ** (ls + fac)
        return noise

    best = None
    results = {}

    folds_of = {}
    best_noise = {}
    # the criterion of each searched quantity; under "split" (see the module docstring) the noise
    # and kappa by the log score while the noise is searched, kappa alone by the mean's error once
    # the noise is fixed (`ProMP.fit`'s second and fourth passes)
    k_crit = "mean" if criterion == "mean" or (criterion == "split" and noise_fixed is not None) else "log"
    crit_of = {"s": "mean" if criterion == "mean" else "log", "k": k_crit}
    cur = crit_of["s"]

    def stage(kind):
        """Search ``kind`` ("s" or "k") next: under another criterion than the last stage's, the
        best so far is forgotten (a conditional maximum under the new criterion, from the
        current point)."""
        nonlocal best, cur
        if crit_of[kind] != cur:
            cur = crit_of[kind]
            if best is not None:
                _, ls, lk, fac, _, _ = best
                best = None
                consider(ls, lk, fac)

    def consider(ls, lk, fac, guard=False):
        """Score a candidate under the current criterion; it becomes the best if it scores higher
        (with ``guard``: higher by more than the standard error of the per-fold differences, the
        one-standard-error rule)."""
        nonlocal best
        key = (round(ls, 6), round(lk, 6), tuple(np.round(fac, 6)), cur)
        if key in results:
            val = results[key]
            if best is None:
                best = (val, ls, lk, fac.copy(), key, best_noise[key])
            return val
        kappa = kappa_fixed if kappa_fixed is not None else 10.0 ** lk
        per, noise = scorer.score(noise_of(ls, fac), kappa, cur)
        val = float(np.mean(per))
        if not np.isfinite(val):
            val = -np.inf
        results[key] = val
        folds_of[key] = per
        best_noise[key] = noise
        better = best is None or val > best[0]
        if better and guard and np.isfinite(val):
            d = per - folds_of[best[4]]
            better = float(np.mean(d)) > float(np.std(d, ddof=1)) / math.sqrt(d.size)
        if better:
            best = (val, ls, lk, fac.copy(), key, noise)
        return val

    fac0 = np.zeros(D)
    lk_start = 0.0 if kappa_start is None else float(np.log10(kappa_start))  # kappa = 1, the EM's
    ls_start = 0.0
    search_s = noise_fixed is None

    def climb(values, start, f):
        """From the grid value nearest ``start``, step along ``values`` in each direction while the
        score rises (a unimodal profile is searched in a few evaluations)."""
        i0 = int(np.argmin(np.abs(values - start)))
        f(values[i0])
        for step in (-1, 1):
            j = i0 + step
            while 0 <= j < values.size:
                before = best[0]
                f(values[j])
                if not best[0] > before:
                    break
                j += step

    def sweep_s(lk):
        stage("s")
        if search_s and search == "climb":
            climb(S_DECADES, best[1] if best is not None else ls_start, lambda x: consider(x, lk, fac0))
        elif search_s:
            for ls in S_DECADES:
                consider(ls, lk, fac0)
        else:
            consider(ls_start, lk, fac0)
        return best[1]

    def sweep_k(ls):
        stage("k")
        if kappa_fixed is None and search == "climb":
            climb(KAPPA_DECADES, best[2] if best is not None else lk_start, lambda x: consider(ls, x, fac0))
        elif kappa_fixed is None:
            for lk in KAPPA_DECADES:
                consider(ls, lk, fac0)
        else:
            consider(ls, lk_start, fac0)
        return best[2]

    def _flat_below(b):
        """At the lowest kappa decade, has the kappa criterion converged? Sigma(kappa) tends to S as
        kappa -> 0 (linearly in kappa), so the criterion's gain per decade shrinks about tenfold
        per decade there; the lowest decade counts as the limit kappa -> 0, not as the edge of
        the range, when the step to it from the next decade up gains less than the criterion's
        own standard error (the spread of its per-held-out-demo values / sqrt(their number)).
        The kappa profiles searched (at any noise, e.g. the one the kappa sweep ran at before the
        noise moved) must all have converged there; without such a pair of decades it warns."""
        _, _, lk_b, fac_b, _, _ = b
        tail = (tuple(np.round(fac_b, 6)), crit_of["k"])
        pairs = [(k, (k[0], round(lk_b + 1.0, 6)) + tail) for k in folds_of
                 if k[1] == round(lk_b, 6) and k[2:] == tail]
        pairs = [(lo, up) for lo, up in pairs if up in folds_of and folds_of[lo].size > 1]
        if not pairs:
            return False
        return all(float(np.mean(folds_of[lo]) - np.mean(folds_of[up]))
                   <= float(np.std(folds_of[lo], ddof=1)) / math.sqrt(folds_of[lo].size) for lo, up in pairs)

    # 1. coordinate sweeps over decades: s at kappa = 1, kappa at that s, s again at that kappa
    ls = sweep_s(lk_start)
    lk = sweep_k(ls)
    ls = sweep_s(lk)
    edge = []
    if search_s and best[1] in (S_DECADES[0], S_DECADES[-1]):
        edge.append(f"noise factor s = 1e{best[1]:+.0f} (range 1e{S_DECADES[0]:+.0f}..1e{S_DECADES[-1]:+.0f})")
    kappa_floor = kappa_fixed is None and best[2] == KAPPA_DECADES[0] and _flat_below(best)
    if kappa_fixed is None and best[2] in (KAPPA_DECADES[0], KAPPA_DECADES[-1]) and not kappa_floor:
        edge.append(f"prior strength kappa = 1e{best[2]:+.0f} (range 1e{KAPPA_DECADES[0]:+.0f}.."
                    f"1e{KAPPA_DECADES[-1]:+.0f})")
    # 2. half-decade refinement, one coordinate at a time
    if search_s:
        stage("s")
        ls0, lk0 = best[1], best[2]
        for step in (-0.5, 0.5):
            consider(ls0 + step, lk0, fac0)
    if kappa_fixed is None:
        stage("k")
        ls0, lk0 = best[1], best[2]
        for step in (-0.5, 0.5):
            consider(ls0, lk0 + step, fac0)
    # 3. per-DoF noise factors (of the DoFs not profiled), coordinate ascent in half decades
    free = [d for d in range(D) if d not in prof]
    if search_s and len(free) > 1:
        stage("s")
        _, ls, lk, fac, _, _ = best
        for _ in range(2 if search == "sweep" else 1):
            moved = False
            for d in free:
                for step in (-0.5, 0.5):
                    f = best[3].copy()
                    f[d] += step
                    if abs(f[d]) > 2.0:
                        continue
                    before = best[0]
                    consider(ls, lk, f, guard=True)
                    moved |= best[0] > before
            if not moved:
                break
    val, ls, lk, fac, _, noise = best
    kappa = float(kappa_fixed) if kappa_fixed is not None else float(10.0 ** lk)
    pred = scorer.predictions(np.ascontiguousarray(noise[list(dims)]), kappa)  # with the variance
    if cur == "mean":  # scored by its mean alone: the never-observed DoFs' noise from the full prediction
        noise = scorer.with_profile(noise, pred)
    ls_dof = np.log10(noise / v)
    # a never-observed DoF's noise at the grid's floor: its predicted band needs no noise at all
    floor = [d for d in prof if ls_dof[d] <= PROFILE_DECADES[0] + 1e-9]
    for d in prof:
        if ls_dof[d] >= PROFILE_DECADES[-1] - 1e-9:
            edge.append(f"noise factor of never-observed DoF {d} s = 1e{ls_dof[d]:+.2f} (range "
                        f"1e{PROFILE_DECADES[0]:+.0f}..1e{PROFILE_DECADES[-1]:+.0f})")
    if edge:
        warnings.warn("calibration chose a value at the edge of its search range: " + "; ".join(edge)
                      + f" (noise_var {np.array2string(noise, precision=3)}, kappa {kappa:.3g})",
                      CalibrationWarning, stacklevel=3)
    log_score = float(val) if cur == "log" else float(np.mean(scorer.per_fold(pred, noise[list(tdims)])))
    scale = band_scale(pred, noise[list(tdims)])
    col_scale = np.ones(nT)
    col_scale[obs_cols] = scale
    band = scorer.coverage(pred, noise[list(tdims)], col_scale)
    return {"noise_var": noise, "prior_strength": kappa, "score": float(val), "log_score": log_score,
            "score_per_fold": [float(x) for x in folds_of[best[4]]], "score_criterion": cur, "coverage": band,
            "band_scale": scale,
            "band_dims": [tdims[j] for j in obs_cols] if scale != 1.0 else [],
            "criterion": criterion, "n_evals": scorer.n_evals,
            "seconds": time.perf_counter() - t0, "folds": [int(i) for i in scorer.folds],
            "fractions": [list(f) for f in fr_of] if len(set(fr_of)) > 1 else list(fr_of[0]),
            "dims": list(dims), "target_dims": list(tdims), "profiled_dims": list(prof),
            "log10_s": float(ls) if search_s else None,
            "log10_s_dof": [float(x) for x in ls_dof] if (search_s or prof) else None,
            "log10_kappa": float(lk) if kappa_fixed is None else None, "edge": edge,
            "noise_at_floor": floor, "kappa_at_floor": bool(kappa_floor), "search": search,
            "trace": [[k[0], k[1], list(k[2]), v] + ([k[3]] if criterion == "split" else [])
                      for k, v in results.items()]}
