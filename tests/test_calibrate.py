"""The calibrated observation model of inference (promp/calibrate.py) and its plumbing."""

import os
import pickle
import sys
import warnings

import numpy as np
import pytest

from handover_sim.errors import FileFormatError, InvalidInputError, UnknownNameError
from handover_sim.promp import ProMP
from handover_sim.promp import calibrate as calib
from handover_sim.promp import learn
from handover_sim.promp.calibrate import CalibrationWarning, TooFewDemosError

from synthetic_demos import DT, off_span_demos
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "scripts"))


_demos = off_span_demos  # (K, seed) -> K demos


def test_calibrated_fit_sets_values_and_keeps_em_noise_apart():
    demos = _demos(6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT)
    m0 = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    # the EM is untouched by calibration
    np.testing.assert_array_equal(m.noise_var_, m0.noise_var_)
    np.testing.assert_array_equal(m.Sigma_w_, m0.Sigma_w_)
    assert m.predict_noise_var_.shape == (2,) and np.all(m.predict_noise_var_ > 0)
    assert m.prior_strength_ > 0 and m.phase_sampling_ == "grid"
    assert m0.prior_strength_ is None and m0.phase_sampling_ == "prior"
    np.testing.assert_array_equal(m0.predict_noise_var_, m0.noise_var_)
    # the out-of-span detail makes the predictive noise larger than the within-demo residual
    assert np.all(m.predict_noise_var_ > m.noise_var_)
    # the weight distribution of inference is refitted under the predictive noise: the EM with
    # that noise fixed, so its mean differs from the EM's with the residual noise
    assert m.mu_w_predict_.shape == m.mu_w_.shape and not np.array_equal(m.mu_w_predict_, m.mu_w_)
    assert m.calibration_["refit_iter"] >= 1
    assert np.isfinite(m.calibration_["score"])


def test_calibrate_false_is_the_uncalibrated_path_and_overrides_reach_it(tmp_path):
    demos = _demos(6)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT)
    m0 = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    m0_copy = pickle.loads(pickle.dumps(m0))  # before its moment S is computed (on first use)
    y = demos[0][:30]
    # prior sampling draws the uncalibrated model's samples; the calibrated values passed
    # explicitly give the default prediction bit for bit; another noise changes it
    p0 = m0.predict(y, DT, rng=3)
    p = m.predict(y, DT, rng=3, sampling="prior")
    np.testing.assert_array_equal(p.phase_samples, p0.phase_samples)
    pd = m.predict(y, DT, rng=3)
    pe = m.predict(y, DT, rng=3, noise_var=m.predict_noise_var_, prior_strength=m.prior_strength_)
    np.testing.assert_array_equal(pe.mean, pd.mean)
    pn = m.predict(y, DT, rng=3, noise_var=m.noise_var_, horizon=80)
    assert np.max(np.abs(pn.var - m.predict(y, DT, rng=3, horizon=80).var)) > 0
    # online with the calibrated values equals predict with them
    op = m.online(rng=5)
    for r in y:
        op.update(r)
    pb = m.predict(y, DT, rng=5)
    po = op.predict()
    np.testing.assert_allclose(po.mean, pb.mean, rtol=0, atol=1e-9)
    np.testing.assert_allclose(po.var, pb.var, rtol=0, atol=1e-9)
    with pytest.raises(InvalidInputError):
        m.predict(y, DT, prior_strength=-1.0)
    # an uncalibrated fit keeps the moment S behind Sigma(kappa): at the EM's own kappa it predicts
    # as the fit does, up to the one E-step between Sigma_w_ and S (tight here: the EM converged
    # to its default tol, 1e-7 relative); another kappa moves the prediction
    assert m0.converged_
    p0h = m0.predict(y, DT, rng=3, horizon=80)
    pk = m0.predict(y, DT, rng=3, horizon=80, prior_strength=m0.cov_prior_)
    np.testing.assert_allclose(pk.mean, p0h.mean, rtol=0, atol=1e-4 * np.ptp(p0h.mean))
    pk = m0.predict(y, DT, rng=3, horizon=80, prior_strength=100.0)
    assert np.max(np.abs(pk.mean - p0h.mean)) > 1e-2 * np.ptp(p0h.mean)
    np.testing.assert_array_equal(m0_copy.predict(y, DT, rng=3, horizon=80, prior_strength=100.0).mean, pk.mean)
    m0.save(tmp_path / "m0.npz")  # S is saved with the model
    pl = ProMP.load(tmp_path / "m0.npz").predict(y, DT, rng=3, horizon=80, prior_strength=100.0)
    np.testing.assert_array_equal(pl.mean, pk.mean)
    # a model without S (a file saved before every fit kept it) names the cause
    m0.weight_scatter_ = None
    with pytest.raises(InvalidInputError, match="weight_scatter_"):
        m0.predict(y, DT, prior_strength=1.0)


def test_user_fixed_values_are_not_calibrated():
    demos = _demos(5)
    m = ProMP(2, n_basis=6, noise_var=[1e-4, 1e-4], cov_prior=1e-3).fit(demos, DT)
    assert m.calibration_ is None and m.phase_sampling_ == "prior"
    np.testing.assert_array_equal(m.predict_noise_var_, [1e-4, 1e-4])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m2 = ProMP(2, n_basis=6, noise_var=[1e-4, 1e-4]).fit(demos, DT)
    np.testing.assert_array_equal(m2.predict_noise_var_, [1e-4, 1e-4])
    assert m2.prior_strength_ is not None


def test_fewer_than_three_demos_falls_back_with_a_warning_never_nan():
    demos = _demos(2)
    with pytest.warns(CalibrationWarning, match="needs >= 3 demos"):
        m = ProMP(2, n_basis=6).fit(demos, DT)
    assert m.calibration_ is None
    p = m.predict(demos[0][:20], DT, rng=0)
    assert np.all(np.isfinite(p.mean)) and np.all(np.isfinite(p.var))
    with pytest.raises(TooFewDemosError):
        calib.calibrate(demos, DT, m.basis_, m.phase_, np.zeros((2, 12)), np.zeros((2, 12, 12)),
                        np.ones(2), m.alphas_, alpha_floor=1e-6, a_min=0.1)


def test_the_calibration_grid_is_checked_and_sets_the_held_out_grid(monkeypatch):
    """calibrate_grid: an int >= 2, else a named error before any work; the value reaches every
    pass's held-out phase grid (default 50, predict's default samples)."""
    demos = _demos(5)
    for bad in (1, 0, 2.5, True, "50"):
        with pytest.raises(InvalidInputError, match="calibrate_grid must be an int >= 2"):
            ProMP(2, n_basis=6).fit(demos, DT, calibrate_grid=bad)
    seen = []
    real = calib.calibrate

    def spy(*a, **kw):
        seen.append(kw["n_grid"])
        return real(*a, **kw)

    monkeypatch.setattr(calib, "calibrate", spy)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        ProMP(2, n_basis=6).fit(demos, DT)
        assert seen and set(seen) == {50}
        seen.clear()
        ProMP(2, n_basis=6).fit(demos, DT, calibrate_grid=7)
    assert len(seen) >= 2 and set(seen) == {7}


def test_the_held_out_demo_count_is_checked_and_caps_the_held_out_demos():
    """calibrate_max_folds: an int >= 3 (the held-out scheme's least, as fit's 3 demos), else a named
    error before any work (0 used to fail as "no held-out prefix has complete evidence", a
    negative value inside numpy); a cap below K holds out that many demos, evenly spaced."""
    demos = _demos(6)
    for bad in (2, 0, -3, 4.0, True, "5"):
        with pytest.raises(InvalidInputError, match="calibrate_max_folds must be an int >= 3"):
            ProMP(2, n_basis=6).fit(demos, DT, calibrate_max_folds=bad)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT, calibrate_max_folds=3)
        full = ProMP(2, n_basis=6).fit(demos, DT)
    assert m.calibration_["folds"] == [0, 2, 5] and full.calibration_["folds"] == list(range(6))


def test_edge_of_range_warns_with_the_values(monkeypatch):
    # the demos' out-of-span detail needs a noise far above 1e-6 v_d: a range that stops there
    # makes the choice sit on its upper edge
    monkeypatch.setattr(calib, "S_DECADES", np.array([-8.0, -7.0, -6.0]))
    with pytest.warns(CalibrationWarning, match=r"edge of its search range: noise factor s = 1e-6"):
        m = ProMP(2, n_basis=6).fit(_demos(5), DT)
    assert m.calibration_["edge"]


def test_kappa_at_its_floor_is_the_limit_of_no_prior_not_an_edge(monkeypatch):
    """On this set the kappa passes choose the lowest kappa decade, where the criterion has
    converged (Sigma(kappa) -> S as kappa -> 0): no warning, recorded as kappa_at_floor. A range
    whose lowest decade (0.1) still gains more than the criterion's standard error warns with the
    values. (Set 3 was this test's until the noise was chosen again at the mean's kappa, which
    moves its kappa to 0.01; set 2 ends at the floor.)"""
    demos = _demos(12, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT)
    assert m.prior_strength_ < 1e-6 and m.calibration_["kappa_at_floor"] and not m.calibration_["edge"]
    monkeypatch.setattr(calib, "KAPPA_DECADES", np.array([-1.0, 0.0, 1.0, 2.0]))
    with pytest.warns(CalibrationWarning, match=r"edge of its search range: prior strength kappa = 1e-1"):
        m = ProMP(2, n_basis=6).fit(demos, DT)
    # the record names the edge; kappa_at_floor says whether any pass converged there (the log
    # score's first pass can, at 0.1, while the mean's pass still gains below it)
    assert any(e.startswith("prior strength kappa = 1e-1") for e in m.calibration_["edge"])


def test_save_load_round_trip_and_version_1_files(tmp_path):
    demos = _demos(5)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT)
    m.save(tmp_path / "m.npz")
    m2 = ProMP.load(tmp_path / "m.npz")
    for k in ("predict_noise_var_", "Sigma_w_predict_", "mu_w_predict_", "weight_scatter_", "noise_var_",
              "predict_var_scale_"):
        np.testing.assert_array_equal(getattr(m2, k), getattr(m, k))
    assert m2.prior_strength_ == m.prior_strength_ and m2.phase_sampling_ == "grid"
    assert np.all(m.predict_var_scale_ != 1.0)  # the default criterion calibrates the band's factor
    y = demos[1][:30]
    p2, p = m2.predict(y, DT, rng=1), m.predict(y, DT, rng=1)
    np.testing.assert_array_equal(p2.mean, p.mean)
    np.testing.assert_array_equal(p2.var, p.var)
    # a version-2 file written before the band's factor existed predicts with factor 1; a factor
    # that is not > 0 is a malformed file
    z = dict(np.load(tmp_path / "m.npz"))
    z.pop("predict_var_scale_")
    with open(tmp_path / "old2.npz", "wb") as f:
        np.savez(f, **z)
    np.testing.assert_array_equal(ProMP.load(tmp_path / "old2.npz").predict_var_scale_, np.ones(2))
    z["predict_var_scale_"] = np.array([1.0, 0.0])
    with open(tmp_path / "bad.npz", "wb") as f:
        np.savez(f, **z)
    with pytest.raises(FileFormatError, match="predict_var_scale_ must be > 0"):
        ProMP.load(tmp_path / "bad.npz")
    # a version-1 file (written before calibration): inference uses the EM's values, prior sampling
    z = dict(np.load(tmp_path / "m.npz"))
    z["version"] = np.array(1)
    for k in ("predict_noise_var_", "Sigma_w_predict_", "mu_w_predict_", "weight_scatter_"):
        z.pop(k)
    with open(tmp_path / "v1.npz", "wb") as f:
        np.savez(f, **z)
    m1 = ProMP.load(tmp_path / "v1.npz")
    np.testing.assert_array_equal(m1.predict_noise_var_, m.noise_var_)
    assert m1.phase_sampling_ == "prior" and m1.prior_strength_ is None
    assert np.all(np.isfinite(m1.predict(y, DT, rng=1).mean))


def test_phase_grid_quadrature():
    a, lw = calib.phase_grid(1.0, 0.01, 201, a_min=0.1)
    # mean_j p(a_j) / q is the prior's mass within +-3 std (0.9973) times (n - 1) / n (n points on
    # an interval of n - 1 steps); 1e-3 is far above the rule's O(step^2) error at 201 points
    assert abs(np.mean(np.exp(lw)) - 0.9973 * 200 / 201) < 1e-3
    assert a[0, 0] == pytest.approx(0.7) and a[-1, 0] == pytest.approx(1.3)


@pytest.mark.slow
def test_synthetic_proxy_calibrated_defaults_estimate_the_phase():
    """The issue's check on movements from another generator (scripts/calib_proxy.py, seed 0).

    20 test movements: the median alpha error must be <= 5 % with the calibrated defaults and > 5 %
    uncalibrated; the +-2 sigma coverage of the ~14000 unobserved entries must lie in 85-99 %
    (the rows are strongly correlated, so the coverage is a property of the 20 movements, and the
    band is the issue's, not derived from a sample size)."""
    import calib_proxy as cp
    train, test = cp.dataset(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=20).fit(train, cp.DT)
    m0 = ProMP(2, n_basis=20).fit(train, cp.DT, calibrate=False)
    ae, _, cov = cp.evaluate(m, test)
    ae0, _, _ = cp.evaluate(m0, test)
    assert ae <= 0.05 < ae0
    assert 0.85 <= cov <= 0.99


def test_the_proxy_without_gaps_has_the_same_movements():
    """`calib_proxy.py --no-gaps` compares the calibration with and without the training gaps: only
    the 180 gap rows of each training demo may differ, and the test movements not at all."""
    import calib_proxy as cp
    train, test = cp.dataset(3)
    full, test_full = cp.dataset(3, gaps=False)
    for Y, F in zip(train, full):
        gap = np.isnan(Y).any(axis=1)
        assert gap.sum() == 180 and not np.isnan(F).any()
        np.testing.assert_array_equal(Y[~gap], F[~gap])
    for Y, F in zip(test, test_full):
        np.testing.assert_array_equal(Y, F)

def _overlapping_gap_demos():
    """8 short 3-DoF demos (250-320 steps) whose gaps all cover about 40-70 % of the phase: the
    weights there are seen only through basis-function tails (the failure mode of
    `observation.fit_observation_model`'s step 5)."""
    rng = np.random.default_rng(0)
    demos = []
    for k in range(8):
        T = int(rng.integers(250, 320))
        t = np.linspace(0, 1, T)
        a = 1 + 0.1 * rng.standard_normal(3)
        Y = np.stack([a[0] * np.sin(2 * np.pi * t) + 0.02 * np.sin(25 * t + k),
                      a[1] * np.cos(3 * t) + 0.02 * np.cos(31 * t * a[2]),
                      a[2] * t ** 2 + 0.1 * np.sin(7 * t)], axis=1)
        Y[int((0.35 + 0.05 * rng.random()) * T):int((0.7 + 0.05 * rng.random()) * T)] = np.nan
        demos.append(Y)
    return demos


def test_a_wide_prior_of_a_never_observed_dof_is_contained_and_saved(tmp_path):
    """With DoF 2 never observed in the calibration, its weight prior comes out at about 13x its data
    variance when the choice is kept ("warn": PriorSpreadWarning); the default raises its refit
    noise by half-decades until the spread is under the 10x that warns, leaves the observed DoFs'
    noise of inference alone, and the record survives save / load."""
    from handover_sim.promp import PRIOR_SPREAD_WARN, PriorSpreadWarning

    demos = _overlapping_gap_demos()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        with pytest.warns(PriorSpreadWarning, match="of DoF 2 of"):
            kept = ProMP(3, n_basis=20).fit(demos, 0.01, calibrate_dims=[0, 1], calibrate_spread="warn")
        warnings.simplefilter("error", PriorSpreadWarning)
        m = ProMP(3, n_basis=20).fit(demos, 0.01, calibrate_dims=[0, 1])
    (d, before, after, ratio0, ratio1), = m.calibration_["spread_raised"]
    assert d == 2 and after > before and ratio0 > PRIOR_SPREAD_WARN >= ratio1
    np.testing.assert_array_equal(m.predict_noise_var_[:2], kept.predict_noise_var_[:2])
    m.save(tmp_path / "m.npz")
    assert ProMP.load(tmp_path / "m.npz").calibration_["spread_raised"] == m.calibration_["spread_raised"]


def _gapped(K, seed, start):
    """`off_span_demos` with rows start(T)..start(T)+15 of each demo missing."""
    out = []
    for Y in _demos(K, seed):
        Y = Y.copy()
        g = start(Y.shape[0])
        Y[g:g + 15] = np.nan
        out.append(Y)
    return out


def test_complete_evidence_scores_only_gap_free_prefixes():
    demos = _gapped(6, 1, lambda T: 0)  # every held-out prefix has a gap in its evidence
    m = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    stats = [learn.demo_stats(m.basis_(m.phase_.z(a, Y.shape[0], DT)[0]), Y) for a, Y in zip(m.alphas_, demos)]
    mus, covs = calib.weight_moments(stats, m.mu_w_, m.Sigma_w_, m.noise_var_)
    kw = dict(alpha_floor=1e-9, a_min=1.0 / m.max_duration_, noise_fixed=m.noise_var_ * 10, kappa_fixed=0.1)
    args = (demos, DT, m.basis_, m.phase_, mus, covs, m.cov_prior_target_, m.alphas_)
    with pytest.raises(calib.NoCompletePrefixError, match="complete evidence"):
        calib.calibrate(*args, evidence="complete", **kw)
    with pytest.raises(UnknownNameError, match="calibration evidence"):
        calib.calibrate(*args, evidence="gap-free", **kw)
    # gaps after the last fraction's evidence (0.7 T): every prefix is complete, and so the same score
    late = _gapped(6, 1, lambda T: T - 15)
    m = ProMP(2, n_basis=6).fit(late, DT, calibrate=False)
    stats = [learn.demo_stats(m.basis_(m.phase_.z(a, Y.shape[0], DT)[0]), Y) for a, Y in zip(m.alphas_, late)]
    mus, covs = calib.weight_moments(stats, m.mu_w_, m.Sigma_w_, m.noise_var_)
    args = (late, DT, m.basis_, m.phase_, mus, covs, m.cov_prior_target_, m.alphas_)
    s_all = calib.calibrate(*args, **kw)["score"]
    assert calib.calibrate(*args, evidence="complete", **kw)["score"] == s_all
    # gaps in the middle: the 0.7 prefixes (and some 0.5 ones) are left out, so the score moves
    mid = _gapped(6, 1, lambda T: int(0.55 * T))
    m = ProMP(2, n_basis=6).fit(mid, DT, calibrate=False)
    stats = [learn.demo_stats(m.basis_(m.phase_.z(a, Y.shape[0], DT)[0]), Y) for a, Y in zip(m.alphas_, mid)]
    mus, covs = calib.weight_moments(stats, m.mu_w_, m.Sigma_w_, m.noise_var_)
    args = (mid, DT, m.basis_, m.phase_, mus, covs, m.cov_prior_target_, m.alphas_)
    assert calib.calibrate(*args, evidence="complete", **kw)["score"] != calib.calibrate(*args, **kw)["score"]


@pytest.mark.parametrize("seed", [2, 6])  # on this machine seed 2 keeps 1x and seed 6 chooses 10x
def test_refit_search_chooses_a_multiple_and_keeps_the_noise_of_inference(seed):
    demos = _gapped(8, seed, lambda T: int(0.6 * T))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m = ProMP(2, n_basis=6).fit(demos, DT, calibrate_refit="calibrated")  # the refit at the noise itself
        ms = ProMP(2, n_basis=6).fit(demos, DT)  # the default: the search
    rs = ms.calibration_["refit_search"]
    n = len(calib.REFIT_MULTIPLES)
    assert rs["multiples"][:n] == list(calib.REFIT_MULTIPLES) and rs["chosen"] in rs["multiples"]
    # past the first four, one more is tried only while the largest tried is the best
    for j in range(n, len(rs["multiples"])):
        assert rs["multiples"][j] == calib.REFIT_EXTEND[j - n]
        assert rs["score"][j - 1] == max(rs["score"][:j])
    assert rs["evidence"] == "complete" and rs["criterion"] == "mean"
    assert rs["score"][rs["multiples"].index(rs["chosen"])] == max(rs["score"])
    assert "refit_search" not in m.calibration_
    # the noise of inference is the calibrated one either way (no never-observed DoF here); the
    # model is the refit at that noise exactly when 1x is chosen
    np.testing.assert_array_equal(ms.predict_noise_var_, m.predict_noise_var_)
    y = demos[0][:30]
    assert np.array_equal(ms.predict(y, DT).mean, m.predict(y, DT).mean) == (rs["chosen"] == 1.0)
    assert np.array_equal(ms.mu_w_predict_, m.mu_w_predict_) == (rs["chosen"] == 1.0)
    if seed != 2:
        return
    # a gap at the start of every demo leaves no complete prefix: all prefixes are scored
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        m0 = ProMP(2, n_basis=6).fit(_gapped(6, 1, lambda T: 0), DT)
    assert m0.calibration_["refit_search"]["evidence"] == "all"
    with pytest.raises(UnknownNameError, match="calibrate_refit"):
        ProMP(2, n_basis=6).fit(demos, DT, calibrate_refit="always")


def test_refit_search_extends_past_a_best_at_its_top(monkeypatch):
    """Seed 6 of the test above scores 1x < 3x < 10x > 30x (when measured). With the range cut to
    (1, 3) the search goes on to 10x and stops after 30x scores lower: the same choice and the same
    model as the full range. Cut to (1,) with only 3x and 10x beyond, it ends on 10x, the top, by
    less than a standard error over 3x (0.009 nats when measured): converged, so no warning (the
    warning's case is in test_lasa.py)."""
    demos = _gapped(8, 6, lambda T: int(0.6 * T))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        full = ProMP(2, n_basis=6).fit(demos, DT)
    assert full.calibration_["refit_search"]["chosen"] == 10.0  # the premise, else the cuts below test nothing
    monkeypatch.setattr(calib, "REFIT_MULTIPLES", (1.0, 3.0))
    monkeypatch.setattr(calib, "REFIT_EXTEND", (10.0, 30.0, 100.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)  # no edge is reached: no warning
        cut = ProMP(2, n_basis=6).fit(demos, DT)
    rs = cut.calibration_["refit_search"]
    assert rs["multiples"] == [1.0, 3.0, 10.0, 30.0] and rs["chosen"] == 10.0
    assert rs["score"] == full.calibration_["refit_search"]["score"] and "top_converged" not in rs
    y = demos[0][:30]
    np.testing.assert_array_equal(cut.predict(y, DT).mean, full.predict(y, DT).mean)
    monkeypatch.setattr(calib, "REFIT_MULTIPLES", (1.0,))
    monkeypatch.setattr(calib, "REFIT_EXTEND", (3.0, 10.0))
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)
        top = ProMP(2, n_basis=6).fit(demos, DT)
    rs = top.calibration_["refit_search"]
    assert rs["multiples"] == [1.0, 3.0, 10.0] and rs["chosen"] == 10.0 and rs["top_converged"] is True
