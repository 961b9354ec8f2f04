"""Leave-one-out priors of the calibration (promp/calibrate.py, ``fit(calibrate_loo=...)``) and the
numerics of its scoring."""

import copy
import warnings

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.promp import ProMP, learn, observation
from handover_sim.promp import calibrate as calib
from handover_sim.promp import heldout, scorer
from handover_sim.promp.calibrate import CalibrationWarning
from handover_sim.promp.phase import LinearPhase

from synthetic_demos import DT, off_span_demos


_demos = off_span_demos  # (K, seed) -> K demos


def _capture(monkeypatch):
    """Record every call of calibrate.calibrate made by ProMP.fit (args, kwargs, result)."""
    calls = []
    real = calib.calibrate

    def spy(*a, **kw):
        out = real(*a, **kw)
        calls.append((a, kw, copy.deepcopy(out)))  # as returned (fit adds the second pass's to it)
        return out

    monkeypatch.setattr(calib, "calibrate", spy)
    return calls


def _fit(demos, **kw):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", CalibrationWarning)
        return ProMP(2, n_basis=6).fit(demos, DT, **kw)


def test_exact_fold_moments_are_those_of_a_fit_on_the_other_demos(monkeypatch):
    demos = _demos(6)
    calls = _capture(monkeypatch)
    _fit(demos, calibrate_loo="exact")
    fm = calls[0][1]["fold_moments"]  # the first pass: priors of the EM on the other demos
    for i in (0, 3):
        rest = [j for j in range(6) if j != i]
        mean, S, tv = fm(i, np.array(rest))
        m = ProMP(2, n_basis=6).fit([demos[j] for j in rest], DT, calibrate=False)
        stats = [learn.demo_stats(m.basis_(LinearPhase().z(a, demos[j].shape[0], DT)[0]), demos[j])
                 for a, j in zip(m.alphas_, rest)]
        mus, covs = calib.weight_moments(stats, m.mu_w_, m.Sigma_w_, m.noise_var_)
        # the same computation in another order (a separate model): equal to rounding
        np.testing.assert_allclose(mean, mus.mean(axis=0), rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(S, calib.scatter(mus, covs), rtol=1e-8, atol=1e-14)
        np.testing.assert_allclose(tv, m.cov_prior_target_, rtol=1e-12)


def test_shared_moments_leak_the_held_out_demo_and_exact_removes_it(monkeypatch):
    """The shared EM's moments saw the held-out demo, so its held-out score is optimistic: higher
    than the exact leave-one-out score at the same (noise, kappa). Here (6 demos, 12 weights) by
    about 0.013 nats per predicted value: the test asks for 1e-3, far above the score's rounding
    (1e-10 relative, the equality tests of this file). One warm-started EM iteration per fold
    (``calibrate_loo=1``) lies between the two: it removes part of the leakage."""
    demos = _demos(6)
    calls = _capture(monkeypatch)
    m = _fit(demos)
    a, kw, rec = calls[0]
    chosen = dict(kw, noise_fixed=np.asarray(rec["noise_var"]), kappa_fixed=rec["prior_strength"])
    chosen.pop("setup")
    scores = {}
    for loo in ("shared", "exact", 1):
        fm = observation.fold_moments(m, _stats(m, demos), m.mu_w_, m.Sigma_w_, m.noise_var_, None, loo,
                             1e-8 * np.nanvar(np.concatenate(demos), axis=0), 100, 1e-7)
        scores[loo] = calib.calibrate(*a, **dict(chosen, fold_moments=fm))["score"]
    assert scores["shared"] - scores["exact"] > 1e-3
    assert scores["exact"] < scores[1] < scores["shared"]


def _stats(m, demos):
    return [learn.demo_stats(m.basis_(LinearPhase().z(a, Y.shape[0], DT)[0]), Y) for a, Y in zip(m.alphas_, demos)]


@pytest.mark.parametrize("bad", ["approx", -1, 1.5, True])
def test_bad_calibrate_loo_is_a_named_error(bad):
    with pytest.raises(InvalidInputError, match="calibrate_loo"):
        ProMP(2, n_basis=6).fit(_demos(4), DT, calibrate_loo=bad)


def test_shared_fold_moments_given_explicitly_change_nothing(monkeypatch):
    demos = _demos(6)
    calls = _capture(monkeypatch)
    _fit(demos)
    a, kw, rec = calls[0]
    mus, covs = a[4], a[5]

    def fm(i, rest):
        E = mus[rest] - mus[rest].mean(axis=0)
        return mus[rest].mean(axis=0), (E.T @ E + covs[rest].sum(axis=0)) / len(rest)

    kw = dict(kw, setup=None)
    ref = calib.calibrate(*a, **kw)
    out = calib.calibrate(*a, **dict(kw, fold_moments=fm))
    np.testing.assert_allclose(out["noise_var"], ref["noise_var"], rtol=0)
    assert out["prior_strength"] == ref["prior_strength"]
    assert out["score"] == pytest.approx(ref["score"], rel=1e-10)


def test_shared_setup_and_refined_grid_cache_change_nothing(monkeypatch):
    """The grids shared by fit's two passes and the refined grids cached per prefix give the
    scores of a computation without them (to rounding)."""
    demos = _demos(6)
    calls = _capture(monkeypatch)
    _fit(demos, calibrate_refine=3)
    a, kw, rec = calls[0]
    a2, kw2, rec2 = calls[1]
    assert kw["setup"] is kw2["setup"] and kw["setup"]  # the second pass reused the first's grids
    monkeypatch.setattr(scorer, "REFINE_CACHE", 0)  # where the held-out predictions read it
    fresh = calib.calibrate(*a2, **dict(kw2, setup=None))
    assert fresh["prior_strength"] == rec2["prior_strength"]
    np.testing.assert_allclose(fresh["noise_var"], rec2["noise_var"], rtol=0)
    assert fresh["score"] == pytest.approx(rec2["score"], rel=1e-10)


def test_posterior_moments_by_one_factorisation_match_a_direct_solve():
    rng = np.random.default_rng(3)
    G, o, N = 5, 2, 4
    Psi = rng.random((G, 30, N))
    Y = rng.standard_normal((30, o))
    st = heldout.stats_grid(Psi, Y)
    X = rng.standard_normal((o * N, o * N))
    Sig = X @ X.T + np.eye(o * N)
    Lam = np.linalg.solve(Sig, np.eye(o * N))
    mu = rng.standard_normal(o * N)
    noise = np.array([0.3, 0.1])
    Jt = rng.standard_normal((o * N, 7))
    A, bm, r, n, b = heldout.prior_terms(st, mu)
    ll, Ls = heldout.posteriors(Lam[None], np.array([np.linalg.slogdet(Sig)[1]]), A[None], bm[None], r[None],
                               n[None], noise)
    ll = ll[0]
    sel = np.array([0, 2, 4])
    Jm, Zt = heldout.kept_moments(Ls[0][sel], sel, Lam @ mu, b, noise, Jt.T)
    Z = np.swapaxes(Zt, 1, 2)
    for k, g in enumerate(sel):
        P = Lam.copy()
        for d in range(o):
            P[d * N:(d + 1) * N, d * N:(d + 1) * N] += A[g, d] / noise[d]  # eq. (12)
        h = Lam @ mu + (b[g] / noise[:, None]).ravel()  # eq. (13)
        np.testing.assert_allclose(Jm[k], Jt.T @ np.linalg.solve(P, h), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(Z[k].T @ Z[k], Jt.T @ np.linalg.solve(P, Jt), rtol=1e-10, atol=1e-12)
        # eq. (20)-(22): log N(y; Psi mu, R + Psi Sigma Psi^T), Y's rows stacked per DoF
        Phi = np.kron(np.eye(o), Psi[g])
        C = Phi @ Sig @ Phi.T + np.kron(np.diag(noise), np.eye(30))
        r = Y.T.ravel() - Phi @ mu
        ref = -0.5 * (r @ np.linalg.solve(C, r) + np.linalg.slogdet(C)[1] + r.size * np.log(2 * np.pi))
        assert ll[g] == pytest.approx(ref, rel=1e-10)


def test_batched_posteriors_match_one_prefix_at_a_time_and_the_fallback(monkeypatch):
    """`_posteriors` factorises many prefixes in chunks; each prefix's evidence and factors must not
    depend on the chunk it is in, nor on the fallback (`gaussian.chol` and a triangular solve)
    taken when a bordered factorisation fails, and ``select`` returns the factors it names."""
    rng = np.random.default_rng(5)
    G, o, N, B = 4, 2, 3, 5
    terms, Lams, lds = [], [], []
    for _ in range(B):
        Psi = rng.random((G, 20, N))
        st = heldout.stats_grid(Psi, rng.standard_normal((20, o)))
        X = rng.standard_normal((o * N, o * N))
        Sig = X @ X.T + np.eye(o * N)
        Lams.append(np.linalg.solve(Sig, np.eye(o * N)))
        lds.append(np.linalg.slogdet(Sig)[1])
        terms.append(heldout.prior_terms(st, rng.standard_normal(o * N)))
    stack = [np.stack([t[k] for t in terms]) for k in range(4)]
    noise = np.array([0.2, 0.05])
    monkeypatch.setattr(heldout, "CHUNK", 2 * G)  # chunks of 2 prefixes: 3 chunks for 5
    ll, Ls = heldout.posteriors(np.stack(Lams), np.array(lds), *stack, noise)
    assert ll.shape == (B, G) and len(Ls) == B
    for i in range(B):
        ll1, L1 = heldout.posteriors(Lams[i][None], np.array([lds[i]]), *[x[i:i + 1] for x in stack], noise)
        np.testing.assert_allclose(ll[i], ll1[0], rtol=1e-12)
        np.testing.assert_allclose(np.triu(Ls[i]), np.triu(L1[0]), rtol=1e-12, atol=1e-14)
    # ``select``: only the factors asked for, the same bits as those of all points
    asked = []
    ll3, Ls3 = heldout.posteriors(np.stack(Lams), np.array(lds), *stack, noise,
                                 select=lambda b, llb: asked.append((b, llb.copy())) or (None if b == 1 else np.array([3, 0])))
    assert np.array_equal(ll3, ll) and [b for b, _ in asked] == list(range(B))
    assert all(np.array_equal(llb, ll[b]) for b, llb in asked)
    for i in range(B):
        assert Ls3[i] is None if i == 1 else np.array_equal(Ls3[i], Ls[i][[3, 0]])
    real = heldout._potrf
    monkeypatch.setattr(heldout, "_potrf", lambda a: np.ones(a.shape[0], dtype=int))  # every one fails: the fallback
    ll2, Ls2 = heldout.posteriors(np.stack(Lams), np.array(lds), *stack, noise)
    np.testing.assert_allclose(ll2, ll, rtol=1e-12)
    for a, b in zip(Ls2, Ls):
        np.testing.assert_allclose(np.triu(a), np.triu(b), rtol=1e-12, atol=1e-14)
    assert real is not heldout._potrf


def _first_pass(monkeypatch, demos, criterion):
    """The arguments and result of fit's first calibration pass, DoF 0 observed, DoF 1 a target
    that is never observed (as a robot's joints predicted from a person's wrist)."""
    calls = _capture(monkeypatch)
    m = _fit(demos, calibrate_dims=[0], calibrate_target_dims=[1], calibrate_criterion=criterion)
    monkeypatch.undo()
    a, kw, rec = calls[0]
    assert m.calibration_["criterion"] == criterion and kw["criterion"] == criterion
    return a, dict(kw, setup=None), rec


def test_each_criterion_chooses_what_scores_best_under_it(monkeypatch):
    """criterion="mean" chooses the observed DoF's noise and kappa for the held-out squared error
    of the never-observed DoF's predicted mean (per prefix, in logs), "log" for its log score: each choice scores at
    least as well as the other's under its own criterion (both evaluated on the same held-out
    prefixes, the values fixed), and on this set the two choose differently."""
    demos = _demos(12, 0)
    a, kw, log = _first_pass(monkeypatch, demos, "log")
    _, _, mean = _first_pass(monkeypatch, demos, "mean")
    assert (mean["log10_s_dof"][0], mean["prior_strength"]) != (log["log10_s_dof"][0], log["prior_strength"])

    def at(rec, criterion):
        return calib.calibrate(*a, **dict(kw, noise_fixed=np.asarray(rec["noise_var"]),
                                          kappa_fixed=rec["prior_strength"], criterion=criterion))["score"]

    assert mean["score"] == pytest.approx(at(mean, "mean"), rel=1e-10)
    assert log["score"] == pytest.approx(at(log, "log"), rel=1e-10)
    assert mean["score"] > at(log, "mean")
    assert log["score"] > at(mean, "log")
    # the record keeps the log score of the values chosen for the mean (the band's calibration)
    assert mean["log_score"] == pytest.approx(at(mean, "log"), rel=1e-10)


def test_split_chooses_the_noise_as_log_does_then_kappa_for_the_mean_then_the_noise_again(monkeypatch):
    """criterion="split" (fit's default), four passes: the first is the log criterion's (same
    noise, same kappa, same refit); the second, with the noise fixed, chooses kappa for the mean's
    criterion and scores at least as well under it as the log criterion's second-pass kappa; the
    third chooses the noise again by the log score at that kappa, scoring at least as well there
    as the first pass's noise; the fourth chooses kappa for the mean again at the new noise. The
    model predicts with the third pass's noise and the fourth's kappa; the observed target DoFs'
    band gets the record's factor, applied only with the calibrated values. (Fixture seed 0: the
    noise moves in the third pass and the two criteria's kappas differ; with the 24-point grid
    used before, seed 2 was this test's.) The refit search after the four passes (step 4b, tested in
    test_calibrate.py) is turned off so that the four are all the calls."""
    demos = _demos(12, 0)
    log_calls = _capture(monkeypatch)
    m_log = _fit(demos, calibrate_criterion="log", calibrate_refit="calibrated")
    monkeypatch.undo()
    split_calls = _capture(monkeypatch)
    m = _fit(demos, calibrate_refit="calibrated")
    monkeypatch.undo()
    assert m.calibration_["criterion"] == "split" and m.calibration_["noise_moved"]
    (_, _, log1), (_, _, log2) = log_calls
    (_, _, sp1), (a, kw, sp2), (a3, kw3, sp3), (a4, kw4, sp4) = split_calls
    np.testing.assert_array_equal(sp1["noise_var"], log1["noise_var"])
    assert sp1["prior_strength"] == log1["prior_strength"]
    np.testing.assert_array_equal(m.mu_w_predict_, m_log.mu_w_predict_)  # the same refit
    assert sp2["score_criterion"] == "mean" and log2["score_criterion"] == "log"
    assert sp2["prior_strength"] != m_log.prior_strength_

    def mean_score(args, kwargs, kappa):
        return calib.calibrate(*args, **dict(kwargs, setup=None, kappa_fixed=kappa, criterion="mean"))["score"]

    assert sp2["score"] == pytest.approx(mean_score(a, kw, sp2["prior_strength"]), rel=1e-10)
    assert sp2["score"] > mean_score(a, kw, m_log.prior_strength_)
    # the third pass: the noise by the log score at the second pass's kappa
    assert kw3["noise_fixed"] is None and kw3["kappa_fixed"] == sp2["prior_strength"] and kw3["criterion"] == "log"

    def log_score(noise):
        return calib.calibrate(*a3, **dict(kw3, setup=None, noise_fixed=np.asarray(noise, dtype=float)))["score"]

    assert sp3["score"] == pytest.approx(log_score(sp3["noise_var"]), rel=1e-10)
    assert sp3["score"] > log_score(sp1["noise_var"])
    np.testing.assert_array_equal(m.predict_noise_var_, sp3["noise_var"])
    # the fourth: kappa for the mean at that noise
    np.testing.assert_array_equal(kw4["noise_fixed"], sp3["noise_var"])
    assert m.prior_strength_ == sp4["prior_strength"] and sp4["score_criterion"] == "mean"
    assert sp4["score"] == pytest.approx(mean_score(a4, kw4, m.prior_strength_), rel=1e-10)
    for k in calib.KAPPA_DECADES:
        assert sp4["score"] >= mean_score(a4, kw4, 10.0 ** k) - 1e-12
    # the band: factor on both (observed, target) DoFs, 1 under "log"; the default prediction's
    # variance is the one with the calibrated values passed explicitly times the factor
    c = m.calibration_["band_scale"]
    assert m.calibration_["band_dims"] == [0, 1] and c > 0 and c != 1.0
    np.testing.assert_array_equal(m.predict_var_scale_, [c, c])
    np.testing.assert_array_equal(m_log.predict_var_scale_, [1.0, 1.0])
    y = demos[2][:40]
    p = m.predict(y, DT, rng=0, horizon=90)
    pe = m.predict(y, DT, rng=0, horizon=90, noise_var=m.predict_noise_var_, prior_strength=m.prior_strength_)
    np.testing.assert_array_equal(p.mean, pe.mean)
    np.testing.assert_allclose(p.var, c * pe.var, rtol=1e-12)


def test_the_band_factor_maximises_the_held_out_log_score_of_the_band():
    """Two held-out prefixes whose squared errors are 4x and 1x their predicted variance (two
    entries each) give the factor 2.5, the mean ratio, which maximises the Gaussian log score
    sum -1/2 (log(c V) + e^2 / (c V)) over c; masked entries and other columns do not count, and
    the noise adds to the predicted variance."""
    A = np.full((3, 2), 0.5)
    nt = np.array([0.5, 7.0])  # predicted variance 1 in column 0
    tg = np.array([[True, True], [True, True], [False, True]])
    bad = np.array([[4.0, 1e6], [4.0, 1e6], [1e6, 1e6]])  # the masked row and column 1 are ignored
    good = np.array([[1.0, 0.0], [1.0, 0.0], [1e6, 0.0]])
    pred = [[(bad, A, tg)], [(good, A, tg)]]
    c = calib.band_factor(pred, [0], nt)
    assert c == pytest.approx(2.5)
    e = np.array([4.0, 4.0, 1.0, 1.0])

    def log_score(x):
        return float(np.sum(-0.5 * (np.log(x) + e / x)))

    assert log_score(c) > max(log_score(0.99 * c), log_score(1.01 * c))
    assert calib.band_factor([[(bad, A, tg), (bad, A, tg)]], [0], nt) == pytest.approx(4.0)
    no_entries = np.zeros((3, 2), dtype=bool)
    assert calib.band_factor([[(bad, A, no_entries)]], [0], nt) == 1.0


def test_the_mean_criterion_counts_each_prefix_by_its_relative_error():
    """The "mean" score of a held-out demo is minus sum_p n_p log MSE_p (units of v_d): doubling an
    early prefix's large errors costs as much as doubling a late prefix's small ones, where a plain
    sum of squared errors would see only the early prefix."""
    v_t = np.array([4.0, 0.25])
    tg = np.ones((5, 2), dtype=bool)
    early, late = np.full((5, 2), 100.0) * v_t, np.full((5, 2), 0.01) * v_t  # MSE 100 and 0.01

    def score(a, b):
        return float(calib.prefix_log_mse([[(a, None, tg), (b, None, tg)]], v_t, 20)[0])

    base = score(early, late)
    assert base == pytest.approx(-(10 * np.log(100.0) + 10 * np.log(0.01)) / 20)
    assert score(2 * early, late) == pytest.approx(score(early, 2 * late)) == pytest.approx(base - np.log(2) / 2)
    # masked entries do not count; a prefix predicted exactly scores at the floor, not +inf
    half = tg.copy()
    half[:, 1] = False
    assert float(calib.prefix_log_mse([[(early, None, half)]], v_t, 5)[0]) == pytest.approx(-np.log(100.0))
    assert np.isfinite(calib.prefix_log_mse([[(0 * early, None, tg)]], v_t, 10)[0])


def test_unknown_criterion_is_a_named_error():
    with pytest.raises(UnknownNameError, match="unknown calibration criterion 'mse'; valid names: log, mean, split"):
        ProMP(2, n_basis=6).fit(_demos(4), DT, calibrate_criterion="mse")


def test_the_mean_criterion_calibrates_the_band_of_never_observed_dofs_to_its_coverage(monkeypatch):
    """Under criterion="mean" each never-observed DoF's noise is the smallest of the grid whose
    +-2 sd band holds the nominal 95.45 % of its held-out entries: the recorded held-out coverage
    reaches it, and one quarter-decade less noise falls below it. (With one never-observed
    target DoF the record's coverage is that DoF's.)"""
    demos = _demos(12, 1)
    a, kw, mean = _first_pass(monkeypatch, demos, "mean")
    assert mean["coverage"] >= calib.BAND_COVERAGE
    less = np.asarray(mean["noise_var"], dtype=float).copy()
    less[1] *= 10.0 ** -0.25
    under = calib.calibrate(*a, **dict(kw, noise_fixed=less, kappa_fixed=mean["prior_strength"],
                                       criterion="mean"))
    assert under["coverage"] < calib.BAND_COVERAGE
    # the log criterion's band is the log score's choice, not bound to the nominal coverage
    _, _, log = _first_pass(monkeypatch, demos, "log")
    assert 0.0 < log["coverage"] <= 1.0


def test_split_with_a_never_observed_target_profiles_its_noise_after_the_noise_moves(monkeypatch):
    """Under the default with DoF 0 observed and DoF 1 a never-observed target (a robot's joint
    predicted from a person's wrist): the third pass moves the observed DoF's noise, the fourth
    pass runs at that noise and chooses the never-observed DoF's noise again on its own entries;
    the model predicts with those two. (Fixture seed 1: the noise moves there.) The refit search after
    the four passes is turned off (see the test above)."""
    demos = _demos(12, 1)
    calls = _capture(monkeypatch)
    m = _fit(demos, calibrate_dims=[0], calibrate_target_dims=[0, 1], calibrate_refit="calibrated")
    monkeypatch.undo()
    assert m.calibration_["noise_moved"] and m.calibration_["profiled_dims"] == [1]
    (_, _, sp1), _, (_, kw3, sp3), (_, kw4, sp4) = calls
    assert kw3["noise_fixed"] is None and kw4["profile_targets"]
    assert sp3["noise_var"][0] != sp1["noise_var"][0]
    assert kw4["noise_fixed"][0] == sp3["noise_var"][0]
    np.testing.assert_array_equal(m.predict_noise_var_, sp4["noise_var"])
    assert m.predict_noise_var_[0] == sp3["noise_var"][0]
    assert m.calibration_["log10_s_dof"][1] == pytest.approx(np.log10(sp4["noise_var"][1] / m.cov_prior_target_[1]))


def _scorer_of(a, kw, **over):
    """`scorer.HeldOutScorer` on a captured calibration's inputs (``a``, ``kw``), with ``over``
    replacing its keyword arguments (default: the calibration's own, no profiled DoFs)."""
    demos_, dt, basis, phase, mus, covs, target_var, alphas = a
    fr = kw["fractions"]
    fr_of = list(fr) if np.ndim(fr[0]) == 1 else [tuple(fr)] * len(demos_)
    args = dict(alpha_floor=kw["alpha_floor"], a_min=kw["a_min"],
                dims=tuple(kw["dims"]) if kw.get("dims") is not None else tuple(range(2)), tdims=(0, 1),
                fr_of=fr_of, prof=(), n_grid=kw.get("n_grid", calib.N_GRID),
                max_folds=kw.get("max_folds", calib.MAX_FOLDS), grid_rounds=kw.get("grid_rounds", 0),
                fold_moments=kw.get("fold_moments"), setup=None, evidence=kw.get("evidence", "all"), fractions=fr,
                criterion=kw["criterion"])
    args.update(over)
    return scorer.HeldOutScorer(demos_, dt, basis, phase, mus, covs, target_var, alphas, **args)


def test_the_scorer_scores_the_chosen_values_as_the_search_did_and_caches_revisits(monkeypatch):
    """`scorer.HeldOutScorer` built on a calibration's own inputs gives, for the values that
    calibration chose, its recorded per-held-out-demo scores (the same computation, so to rounding:
    1e-12 relative), and scoring them again makes no new prediction."""
    demos = _demos(6)
    calls = _capture(monkeypatch)
    _fit(demos)
    a, kw, rec = calls[0]  # the first pass: noise and kappa searched by the log score
    assert rec["score_criterion"] == "log" and not rec["profiled_dims"]
    sc = _scorer_of(a, kw)
    assert list(sc.folds) == rec["folds"]
    per, noise = sc.score(np.asarray(rec["noise_var"]), rec["prior_strength"], "log")
    np.testing.assert_allclose(per, rec["score_per_fold"], rtol=1e-12)
    np.testing.assert_allclose(noise, rec["noise_var"], rtol=0)
    assert sc.n_evals == 1
    again, _ = sc.score(np.asarray(rec["noise_var"]), rec["prior_strength"], "log")
    assert sc.n_evals == 1 and np.array_equal(again, per)
    # another candidate is a new prediction, and scores lower than the chosen one
    other, _ = sc.score(np.asarray(rec["noise_var"]) * 100.0, rec["prior_strength"], "log")
    assert sc.n_evals == 2 and float(np.mean(other)) < float(np.mean(per))


def test_a_score_of_the_mean_predicts_the_mean_alone_and_matches_the_full_prediction(monkeypatch):
    """Under the mean's criterion the scorer predicts the mean alone (`heldout.kept_mean`: two
    triangular solves per grid point instead of the variance's L^-1 J^T): its squared errors equal
    the full prediction's to rounding, the criterion too, and the candidate counts as one
    evaluation whichever of its predictions is made first. Tolerance: both compute the same
    P^-1 h by backward-stable routes (triangular inverse and products, triangular solves) on
    posterior precisions whose condition numbers here are at most ~1.3e3 (measured), and J m
    agreed to 2e-14 relative; a squared error (y - mean)^2 amplifies that where the error is
    small, hence 1e-8 relative with 1e-14 absolute, which still fails on any real difference (a
    wrong solve is O(1))."""
    demos = _demos(6)
    calls = _capture(monkeypatch)
    _fit(demos)
    a, kw, rec = calls[0]
    sc = _scorer_of(a, kw, dims=(0,), prof=(1,), grid_rounds=0, evidence="all", criterion="mean")
    noise = np.asarray(rec["noise_var"], dtype=float)
    no = np.ascontiguousarray(noise[[0]])
    kappa = rec["prior_strength"]
    per, out_noise = sc.score(noise, kappa, "mean")
    assert sc.n_evals == 1
    np.testing.assert_array_equal(out_noise, noise)  # no profile from a prediction of the mean alone
    mean_only = sc.predictions(no, kappa, need_var=False)
    full = sc.predictions(no, kappa)
    assert sc.n_evals == 1  # the same candidate
    n = 0
    for res_m, res_f in zip(mean_only, full):
        for (e2m, Am, tgm), (e2f, Af, tgf) in zip(res_m, res_f):
            assert Am is None and Af.shape == e2f.shape and np.array_equal(tgm, tgf)
            np.testing.assert_allclose(e2m, e2f, rtol=1e-8, atol=1e-14)
            n += 1
    assert n == sum(len(r) for r in full) > 0
    np.testing.assert_allclose(per, sc.per_fold_mean(full), rtol=1e-8)
    # the profile of the never-observed DoF comes from the full prediction, as under "log"
    prof_noise = sc.with_profile(noise, full)
    assert prof_noise[0] == noise[0] and prof_noise[1] != noise[1]
    _, log_noise = sc.score(noise, kappa, "log")
    np.testing.assert_array_equal(prof_noise, log_noise)


def test_complete_evidence_takes_its_prefixes_from_the_all_evidence_setup_exactly(monkeypatch):
    """A scorer on complete evidence (the refit search's) built from a setup that already holds the
    all-evidence entries of the same held-out demos keeps those prefixes without a gap in their
    evidence: the same held-out set and the same scores, bit for bit, as a scorer built from
    nothing (it only skips recomputing the phase grids' basis and statistics)."""
    gapped = []
    for k, Y in enumerate(_demos(6)):
        Y = Y.copy()
        T = Y.shape[0]
        g0 = int((0.1 + 0.12 * k) * T)  # early gaps spoil every prefix, late ones only the longer
        Y[g0:g0 + T // 8] = np.nan
        gapped.append(Y)
    calls = _capture(monkeypatch)
    _fit(gapped)
    a, kw, rec = calls[0]
    setup = {}
    every = _scorer_of(a, kw, setup=setup, evidence="all")
    reused = _scorer_of(a, kw, setup=setup, evidence="complete")
    fresh = _scorer_of(a, kw, setup={}, evidence="complete")
    assert every.n_pred > reused.n_pred == fresh.n_pred > 0
    assert list(reused.folds) == list(fresh.folds) and len(reused.data) == len(fresh.data) <= len(every.data)
    noise, kappa = np.asarray(rec["noise_var"], dtype=float), rec["prior_strength"]
    for crit in ("log", "mean"):
        got, want = reused.score(noise, kappa, crit), fresh.score(noise, kappa, crit)
        assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])
