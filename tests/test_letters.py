"""Tests of the letter experiments (Sec. IV-A.1, IV-B, IV-C): generators, metrics, and small runs.

The experiment runs use few letters (8-10 train, 5-6 test) and a coarse sweep so that the whole file
stays well under a minute; the full-size figures come from ``handover-sim letters``.
"""

from __future__ import annotations

import os

# One BLAS thread when this file runs alone (numpy not yet imported): the ProMP core factors many
# 40 x 40 matrices, for which multi-threaded OpenBLAS is ~75x slower on a loaded 2-core machine.
# In a full-suite run numpy is already loaded and this has no effect (tests/conftest.py should set it).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import dataclasses  # noqa: E402
import json  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402

from handover_sim.errors import HandoverSimError, InvalidInputError, ShapeError, UnknownNameError
from handover_sim.experiments import letters as L  # noqa: E402
from handover_sim.experiments.letters import suite  # noqa: E402


# --------------------------------------------------------------------------------------------------
# Generators
# --------------------------------------------------------------------------------------------------
def test_letters_shapes_split_and_durations():
    ls = L.make_letters(rng=3)
    assert len(ls.trajectories) == 40 and len(ls.train_idx) == 20 and len(ls.test_idx) == 20
    assert set(ls.train_idx).isdisjoint(ls.test_idx)
    assert set(ls.train_idx) | set(ls.test_idx) == set(range(40))
    T = ls.lengths
    assert T.min() >= 355 and T.max() <= 1129
    # alpha ~ N(0.185, 0.05^2) truncated to the range: 40 draws span most of it. Simulated over 20000
    # seeds, the spread max/min of 40 durations is <= 1.8 with probability 3.5e-4 (median 2.7).
    assert T.max() / T.min() > 1.8
    for y, yt, z, a in zip(ls.trajectories, ls.truth, ls.phases, ls.alphas[:, 0]):
        assert y.shape == yt.shape == (len(z), 2)
        assert z[0] == 0.0 and z[-1] == 1.0
        assert a == pytest.approx(1.0 / ((len(y) - 1) * ls.dt))  # eq. (1)
    # the noise is what the config says: residual std within 5% of 0.005 (n ~ 40 x 600 x 2 samples,
    # relative std error of a std estimate ~ 1/sqrt(2n) < 0.1%)
    r = np.concatenate([(y - yt).ravel() for y, yt in zip(ls.trajectories, ls.truth)])
    assert np.std(r) == pytest.approx(0.005, rel=0.05)


def test_letters_are_deterministic_and_seed_dependent():
    a, b, c = L.make_letters(rng=7), L.make_letters(rng=7), L.make_letters(rng=8)
    assert all(np.array_equal(x, y) for x, y in zip(a.trajectories, b.trajectories))
    assert np.array_equal(a.train_idx, b.train_idx)
    assert not np.array_equal(a.weights, c.weights)


def test_letter_shape_is_an_a():
    # The template closes its bowl: the pen passes near its start again (the top right of the bowl)
    # before rising into the stem; the stem ends below the bowl's centre, to the right of it.
    w = L.letter_template(20)
    z = np.linspace(0, 1, 500)
    y = L.render_letter(w, z, 20)
    start = y[0]
    later = y[150:400]
    assert np.min(np.linalg.norm(later - start, axis=1)) < 0.1
    assert y[-1, 0] > 0.4 and y[-1, 1] < -0.3
    assert y[:, 0].min() < -0.4  # the bowl's left side


def test_two_phase_letters_have_both_speed_profiles():
    ls = L.make_two_phase_letters(rng=0)
    a = ls.alphas
    assert a.shape == (40, 2)
    assert (a[:, 0] < a[:, 1]).any() and (a[:, 0] > a[:, 1]).any()
    for z, (a1, a2) in zip(ls.phases, a):
        assert z[0] == 0.0 and z[-1] == 1.0 and np.all(np.diff(z) >= 0)
        # slow start (a1 < a2) means less than half the phase after half the duration, and vice versa
        half = z[len(z) // 2]
        if a1 < 0.8 * a2:
            assert half < 0.5
        elif a1 > 1.25 * a2:
            assert half > 0.5
    b = L.make_two_phase_letters(rng=0)
    assert all(np.array_equal(x, y) for x, y in zip(ls.trajectories, b.trajectories))


def test_remove_random_run():
    y = np.arange(20.0).reshape(10, 2)
    before = y.copy()
    g, start = L.remove_random_run(y, 4, rng=1)
    assert np.array_equal(y, before)  # caller's array untouched
    miss = np.isnan(g[:, 0])
    assert miss.sum() == 4 and np.all(np.flatnonzero(miss) == np.arange(start, start + 4))
    assert not miss[0] and not miss[-1]
    with pytest.raises(InvalidInputError):
        L.remove_random_run(y, 9)
    with pytest.raises(ShapeError):
        L.remove_random_run(np.zeros(5), 1)


def test_rms_and_entropy():
    a = np.zeros((4, 2))
    b = np.tile([3.0, 4.0], (4, 1))
    assert L.rms_error(a, b) == pytest.approx(5.0)  # Euclidean per row, then RMS over rows
    assert L.rms_error(a, b, slice(2, 2)) != L.rms_error(a, b, slice(2, 2))  # empty -> NaN
    with pytest.raises(ShapeError):
        L.rms_error(a, b[:3])
    assert L.phase_entropy(np.full(8, 1 / 8)) == pytest.approx(np.log(8))
    assert L.phase_entropy(np.r_[1.0, np.zeros(7)]) == 0.0


@pytest.mark.parametrize("make", [
    lambda: L.LetterDataConfig(n_train=40),
    lambda: L.LetterDataConfig(dt=0.0),
    lambda: L.LetterDataConfig(min_steps=500, max_steps=400),
    lambda: L.LetterDataConfig(noise_std=float("nan")),
    lambda: L.TwoPhaseDataConfig(rate=-1.0),
    lambda: L.PhaseEstimationConfig(percents=(0, 50)),
    lambda: L.PhaseEstimationConfig(posterior_percents=(33.3,)),
    lambda: L.PhaseEstimationConfig(method="dtw"),
    lambda: L.MissingDataConfig(n_missing=400),
    lambda: L.PhaseParamsConfig(n_phase_params=1),
    lambda: L.PhaseParamsConfig(example_test=99),
])
def test_bad_configs_raise_named_errors(make):
    with pytest.raises(HandoverSimError):
        make()


def test_unknown_method_lists_valid_names():
    with pytest.raises(UnknownNameError, match="lstsq"):
        L.PhaseEstimationConfig(method="dtw")


def test_unknown_calibration_search_lists_valid_names():
    with pytest.raises(UnknownNameError, match="climb"):
        L.PhaseEstimationConfig(calibrate_search="grid")


def test_bad_rng_raises():
    with pytest.raises(InvalidInputError):
        L.make_letters(rng="seven")


# --------------------------------------------------------------------------------------------------
# Small experiment runs (they use the ProMP core)
# --------------------------------------------------------------------------------------------------
SMALL = L.LetterDataConfig(n_trajectories=16, n_train=10)
PCTS = (5, 10, 20, 40, 60, 100)


def _fit_uncalibrated(mp: pytest.MonkeyPatch) -> None:
    """``ProMP.fit`` with ``calibrate=False`` by default while ``mp`` is active (a caller that passes
    ``calibrate`` keeps its own)."""
    from functools import partialmethod

    from handover_sim.promp import ProMP

    mp.setattr(ProMP, "fit", partialmethod(ProMP.fit, calibrate=False))


@pytest.fixture(scope="module")
def phase_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pe")
    cfg = L.PhaseEstimationConfig(data=SMALL, percents=PCTS)
    return out, L.run_phase_estimation(cfg, out, rng=0, progress=False)


@pytest.fixture(scope="module")
def missing_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("md")
    cfg = L.MissingDataConfig(data=SMALL, percents=PCTS, em_max_iter=50)
    # IV-B compares the learning methods (EM vs regression) under the same inference, the paper's:
    # with the calibrated defaults each method would also get its own observation model, and the
    # comparison would mix learning and calibration (the full run's calibrated figures are reported)
    with pytest.MonkeyPatch.context() as mp:
        _fit_uncalibrated(mp)
        return out, L.run_missing_data(cfg, out, rng=0, progress=False)


@pytest.fixture(scope="module")
def params_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("pp")
    # 12 training letters, 20 EM iterations (the costly part), 20 test letters (cheap: one 30% sweep)
    d = L.LetterDataConfig(n_trajectories=32, n_train=12)
    cfg = L.PhaseParamsConfig(data=L.TwoPhaseDataConfig(letters=d), percents=(), em_max_iter=20)
    return out, L.run_phase_params(cfg, out, rng=0, progress=False)


def test_phase_estimation_rms_falls_and_posterior_sharpens(phase_run):
    _, r = phase_run
    mu = np.array(r["rms_mean"])
    rms = np.array(r["rms"])
    # RMS falls as the observed part grows (percents 5, 10, 20, 40, 60, 100). In 5 seeds of this
    # config the mean fell 0.17-0.29 -> 0.08-0.12 (20%) -> 0.05-0.06 (60%) -> 0.003 (100%), and every
    # single test letter had a lower RMS at 100% than at 5%; the checks below hold with wide margins.
    assert np.all(rms[:, 0] > rms[:, -1])
    assert mu[0] > mu[2] > mu[4] > mu[5]
    ent = np.array(r["entropy"])
    # the phase posterior gets sharper (Fig. 3): mean entropy after 60% is below that after 5%
    # (seen: 2.2-3.0 nats at 5%, 0.1-0.3 at 60%; log(50) = 3.9 is a flat posterior)
    assert ent[:, 4].mean() < ent[:, 0].mean()
    # the posterior-mean alpha after 40% is within 5% of the truth on average (seen: 1.5-2.3%)
    assert r["alpha_rel_error_mean"][3] < 0.05


def test_missing_data_em_beats_regression_early(missing_run):
    _, r = missing_run
    em, ls = np.array(r["rms_mean"]["em"]), np.array(r["rms_mean"]["lstsq"])
    # at small observed parts the prior matters most, and EM's is learned from all demos' observed
    # parts (Fig. 10). In 5 seeds the EM / regression ratio at 10% and 20% was 0.56-0.87; at 5%
    # the full run shows near parity (0.20 vs 0.20), so 5% is not asserted.
    assert em[1] < ls[1] and em[2] < ls[2]
    # and EM reconstructs the removed parts of the training letters better (Fig. 9; seen 0.03-0.04
    # vs 0.23-0.30 letter units)
    g = r["summary"]["gap_reconstruction_rms"]
    assert g["em"]["mean"] < 0.5 * g["lstsq"]["mean"]
    f = r["gaps"]["fraction_missing"]
    assert min(f) >= 180 / 1129 - 1e-12 and max(f) <= 180 / 355 + 1e-12


def test_two_parameters_beat_one_on_two_phase_data(params_run):
    _, r = params_run
    s = r["summary"]
    # Fig. 11 effect: the mean RMS after 30% over the 20 test letters. With this config, 6 of 7
    # seeds gave two < one (ratios 0.64-0.92); the 7th a tie (0.197 vs 0.192) after an EM that kept
    # Sigma_alpha narrow. Seed 0 is fixed, so this is deterministic; it fails if the effect is lost.
    assert s["two"]["mean"] < s["one"]["mean"]
    assert s["two_better_fraction"] > 0.5


def test_same_seed_same_numbers():
    d = L.LetterDataConfig(n_trajectories=8, n_train=5)
    cfg = L.PhaseEstimationConfig(data=d, percents=(10, 50), posterior_percents=(10,),
                                  prediction_percents=(50,), summary_percents=(10, 50))
    a = L.run_phase_estimation(cfg, None, rng=11, progress=False)
    b = L.run_phase_estimation(cfg, None, rng=11, progress=False)
    c = L.run_phase_estimation(cfg, None, rng=12, progress=False)
    for k in ("rms", "entropy", "alpha_mean"):
        assert a[k] == b[k]  # bit for bit (JSON-ready lists of floats)
    assert a["rms"] != c["rms"]


def test_run_letters_writes_summary(tmp_path, monkeypatch):
    # the wiring of run_letters (three experiments, summary JSON, printed table) with tiny configs
    d = L.LetterDataConfig(n_trajectories=8, n_train=5)
    tiny = (
        L.PhaseEstimationConfig(data=d, percents=(5, 10, 20, 40, 60), n_samples=10),
        L.MissingDataConfig(data=d, percents=(5, 10, 20, 40, 60), em_max_iter=5, n_samples=10),
        L.PhaseParamsConfig(data=L.TwoPhaseDataConfig(letters=d), percents=(), em_max_iter=3,
                            em_phase_samples=5, n_samples=10, calibrate=False),
    )
    monkeypatch.setattr(suite, "quick_configs", lambda: tiny)
    # the wiring does not depend on the observation model: uncalibrated fits keep it quick (the
    # calibrated experiments are phase_run and params_run above; IV-C passes its own calibrate)
    _fit_uncalibrated(monkeypatch)
    s = L.run_letters(tmp_path, quick=True, seed=5, progress=False)
    with open(tmp_path / "letters_summary.json") as f:
        j = json.load(f)
    assert j == s
    assert set(j) == {"schema", "seed", "quick", "phase_estimation", "missing_data", "phase_params",
                      "wall_time_s"}
    for name in ("phase_estimation.json", "missing_data.json", "phase_params.json"):
        assert (tmp_path / name).is_file()
    text = L.format_summary(s)
    assert "IV-A.1" in text and "IV-B" in text and "IV-C" in text


KEYS = {
    "phase_estimation.json": {"schema", "experiment", "config", "data", "rms_definition", "percents", "rms",
                              "rms_unobserved", "rms_mean", "rms_std", "entropy", "entropy_mean",
                              "alpha_true", "alpha_mean", "alpha_rel_error_mean", "example", "model", "refused",
                              "summary", "figures", "wall_time_s", "seed"},
    "missing_data.json": {"schema", "experiment", "config", "data", "rms_definition", "gaps", "percents",
                          "rms", "rms_unobserved", "rms_mean", "rms_std", "em_better_fraction",
                          "gap_reconstruction_rms", "model", "summary", "figures", "wall_time_s", "seed",
                          "refused"},
    "phase_params.json": {"schema", "experiment", "config", "data", "t_max", "rms_definition",
                          "observed_percent", "rms_at_observed", "rms_unobserved_at_observed", "percents",
                          "rms", "rms_mean", "rms_std", "model", "summary", "figures", "wall_time_s", "seed",
                          "refused"},
}


@pytest.mark.parametrize("fixture,name", [("phase_run", "phase_estimation.json"),
                                          ("missing_run", "missing_data.json"),
                                          ("params_run", "phase_params.json")])
def test_json_has_documented_keys_and_figures(request, fixture, name):
    out, r = request.getfixturevalue(fixture)
    with open(out / name) as f:
        j = json.load(f)
    assert set(j) == KEYS[name]
    assert j["summary"] == r["summary"]
    assert j["schema"].endswith(f"/{L.SCHEMA_VERSION}")
    assert isinstance(j["config"], dict) and "data" in j["config"]
    assert len(j["figures"]) >= 2
    for p in j["figures"]:
        with open(p, "rb") as f:
            assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*"))  # no temporary files left behind


def test_config_is_frozen():
    c = L.PhaseEstimationConfig()
    with pytest.raises(dataclasses.FrozenInstanceError):
        c.n_samples = 3  # type: ignore[misc]
