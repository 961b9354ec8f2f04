"""Tests of the golf-putting experiment (Sec. IV-C, Fig. 12): the generator, the observation cut, a
tiny end-to-end run and bad input."""

from __future__ import annotations

import json

import numpy as np
import pytest

from handover_sim.cli import main
from handover_sim.errors import HandoverSimError, InvalidInputError, ShapeError, UnknownNameError
from handover_sim.experiments import golf as G
from handover_sim.experiments.golf import study
from handover_sim.promp import ProMP


def _measured_times(d: G.PuttingSet, i: int) -> tuple[float, float]:
    """Backswing time (start to the top) and downswing time (end of the transition to impact) read
    from the noise-free stroke."""
    y = d.truth[i]
    top_end = int(np.argmin(y[:, 0]))
    return d.top_row[i] * d.dt, (d.impact_row[i] - top_end) * d.dt


def test_tempo_ratio_is_about_two_to_one():
    # 50 putters x 4 putts: the mean nominal ratio has std sqrt(0.2^2 / 50 + 0.1^2 / 200) = 0.029,
    # so +-0.12 is 4 standard errors.
    d = G.make_putts(G.PuttingConfig(n_putters=50, strokes_per_putter=4, n_train=100), rng=1)
    assert d.ratio.mean() == pytest.approx(2.0, abs=0.12)
    assert d.ratio.min() >= 1.4 and d.ratio.max() <= 2.8
    # the kinematics realise the nominal tempo: impact comes at 46-50 % of the forward blend (the
    # follow-through is 1.0-1.3 x the backswing), so the measured downswing is 0.92-1.0 x nominal,
    # up to one row of sampling on each end
    for i in range(len(d.truth)):
        back, down = _measured_times(d, i)
        assert back == pytest.approx(d.back_time[i], abs=d.dt)
        assert 0.92 * d.down_time[i] - 2 * d.dt <= down <= d.down_time[i] + 2 * d.dt
    # backswing 0.6-0.8 s and downswing 0.3-0.4 s on average
    assert 0.6 <= d.back_time.mean() <= 0.8 and 0.3 <= d.down_time.mean() <= 0.4


def test_amplitude_scales_with_distance_and_timing_does_not():
    d = G.make_putts(G.PuttingConfig(n_putters=50, strokes_per_putter=4, n_train=100), rng=2)
    amp = np.array([-y[:, 0].min() for y in d.truth])
    slope, _ = np.polyfit(d.distance, amp, 1)
    # residual std ~ 8 % of ~0.2 m = 0.016 m; distances uniform on [1, 6] m (std 1.44 m), 200 strokes:
    # slope standard error 0.016 / (1.44 sqrt(200)) = 0.0008 m/m; +-0.004 is 5 of them
    assert slope == pytest.approx(0.05, abs=0.004)
    # the sampled minimum misses the exact top by at most the last 1 % of the amplitude times
    # 1 - min_jerk(5/6) = 0.035 (the transition spans 6 rows): 3.5e-4 relative
    assert np.allclose(amp, d.amplitude, rtol=3.5e-4, atol=0)
    # the timing is drawn independently of the distance: |r| < 4 / sqrt(200) = 0.28
    dur = (d.lengths - 1) * d.dt
    assert abs(np.corrcoef(d.distance, dur)[0, 1]) < 0.28
    # durations differ per stroke and lie in the range the tempo implies (about 1.2-1.8 s)
    assert dur.min() > 1.0 and dur.max() < 2.2 and len(set(d.lengths.tolist())) > 10


def test_strokes_are_metres_at_fixed_dt_and_noise_is_as_configured():
    d = G.make_putts(rng=0)
    for y, yt in zip(d.trajectories, d.truth):
        assert y.shape == yt.shape and y.shape[1] == 3
        assert abs(yt[0, 0]) < 1e-12 and yt[:, 0].min() < -0.05  # starts at the ball, swings back
        assert np.all(np.abs(yt) < 1.0)  # metres: a putting stroke stays within +-1 m
    r = np.concatenate([(y - yt).ravel() for y, yt in zip(d.trajectories, d.truth)])
    # ~40 x 150 x 3 samples: the std estimate's relative error is ~1/sqrt(2n) < 1 %, so 5 % is safe
    assert np.std(r) == pytest.approx(0.001, rel=0.05)


def test_same_seed_same_strokes():
    a, b, c = G.make_putts(rng=7), G.make_putts(rng=7), G.make_putts(rng=8)
    assert all(np.array_equal(x, y) for x, y in zip(a.trajectories, b.trajectories))
    assert np.array_equal(a.train_idx, b.train_idx)
    assert not np.array_equal(a.distance, c.distance)


def test_observation_stops_before_x_reaches_its_minimum():
    y = np.array([[0.0, 0, 0], [-1, 0, 0], [-2, 0, 0], [-1.5, 0, 0], [0.5, 0, 0]])
    assert G.observed_rows(y) == 2  # rows 0 and 1 observed; row 2 is the minimum
    d = G.make_putts(rng=3)
    for y, top, impact in zip(d.trajectories, d.top_row, d.impact_row):
        m = G.observed_rows(y)
        assert y[m, 0] == y[:, 0].min() and np.all(y[:m, 0] > y[m, 0])
        # the recorded minimum lies at the top, give or take the rows where the head moves less than
        # 3 noise stds (3 mm): up to ~0.1 s at the slow end of the backswing, and the 6-row transition
        # plus up to ~0.14 s at the slow start of the slowest forward blend (1.2 s over 0.2 m)
        assert top - 10 <= m <= top + 20 and m < impact
    with pytest.raises(InvalidInputError):
        G.observed_rows(np.array([[-1.0, 0, 0], [0, 0, 0]]))


@pytest.mark.parametrize("make", [
    lambda: G.PuttingConfig(n_train=40),
    lambda: G.PuttingConfig(n_putters=0),
    lambda: G.PuttingConfig(dt=0.0),
    lambda: G.PuttingConfig(ratio_min=2.5),
    lambda: G.PuttingConfig(noise_std=float("nan")),
    lambda: G.PuttingConfig(distance_min=7.0),
    lambda: G.GolfConfig(seeds=()),
    lambda: G.GolfConfig(t_max_factor=0.5),
    lambda: G.GolfConfig(n_phase_params=1),
    lambda: G.GolfConfig(example_test=20),
    lambda: G.GolfConfig(phase_basis="mean"),
    lambda: G.GolfConfig(phase_width=0.0),
    lambda: G.GolfConfig(phase_width=float("inf")),
    lambda: G.GolfConfig(em_phase_proposal="constrain"),
    lambda: G.GolfConfig(calibrate="yes"),
])
def test_bad_configs_raise_named_errors(make):
    with pytest.raises(HandoverSimError):
        make()


def test_bad_stroke_and_rng():
    with pytest.raises(ShapeError):
        G.x_min_row(np.zeros(5))
    with pytest.raises(InvalidInputError):
        G.make_putts(rng="seven")


TINY = G.GolfConfig(data=G.PuttingConfig(n_putters=2, strokes_per_putter=5, n_train=6), seeds=(0,),
                    em_max_iter=3, n_samples=10, example_test=1)


@pytest.fixture(scope="module")
def quick_cli_run(tmp_path_factory):
    """``handover-sim golf --quick`` on the TINY experiment: its folder and its golf.json."""
    out = tmp_path_factory.mktemp("golf")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(study, "quick_config", lambda: TINY)
        assert main(["golf", "--out", str(out), "--quick", "--quiet"]) == 0
    with open(out / "golf.json") as f:
        return out, json.load(f)


def test_cli_quick_run_writes_valid_json_and_figure(quick_cli_run):
    out, j = quick_cli_run
    assert j["schema"] == "handover_sim.golf/2" and j["quick"] is True
    assert j["runs"][0]["phase"]["kind"] == "multi" and j["config"]["phase_basis"] == "t_max"
    assert j["config"]["em_max_iter"] == 3 and j["config"]["data"]["n_train"] == 6
    assert j["paper_cm"]["two"]["mean"] == 18.93
    (run,) = j["runs"]
    assert len(run["rms_cm"]["one"]) == len(run["rms_cm"]["two"]) == 4
    assert all(np.isfinite(run["rms_cm"][m]).all() and min(run["rms_cm"][m]) > 0 for m in ("one", "two"))
    assert all(0 <= v <= 1 for m in ("one", "two") for v in run["coverage_train_x"][m])
    assert (out / "fig12_golf.png").stat().st_size > 10_000
    assert not list(out.glob("*.tmp*"))  # atomic writes leave no temporary files


def test_same_seed_same_numbers(quick_cli_run):
    # the library call again, against the CLI's run of the same seed: the JSON keeps every float
    # exactly (repr round-trips), so any difference of a draw or of the arithmetic shows
    _, j = quick_cli_run
    a = study.run_golf_seed(TINY, 0)
    for m in ("one", "two"):
        assert a["rms_cm"][m].tolist() == j["runs"][0]["rms_cm"][m]


def test_unknown_phase_basis_lists_the_valid_names():
    with pytest.raises(UnknownNameError) as e:
        G.GolfConfig(phase_basis="mean")
    assert "durations" in str(e.value) and "t_max" in str(e.value)
    with pytest.raises(TypeError):  # keyword-only
        G.GolfConfig(G.PuttingConfig())


def test_phase_basis_rules():
    dur = np.array([1.3, 1.4, 1.6])
    ph = study.multi_phase(G.GolfConfig(), dur)  # the core's default: centres at 0 and t_max
    assert ph.t_max == pytest.approx(3.2) and ph.span is None and ph.width is None
    # a basis as wide as t_max hardly changes over one stroke: phi_2 goes from 0.38 to 0.5 (t_max / 2)
    assert 0.37 < ph.phi(0.0)[1] < ph.phi(dur.max())[1] == pytest.approx(0.5)
    ph = study.multi_phase(G.GolfConfig(phase_basis="durations"), dur)
    assert ph.t_max == pytest.approx(3.2) and ph.span == pytest.approx(dur.mean())
    # half-maximum rule: each function holds 16/17 of the rate at its own centre, the two cross at
    # half the mean stroke
    assert ph.phi(0.0)[0] == pytest.approx(16 / 17) and ph.phi(dur.mean())[1] == pytest.approx(16 / 17)
    assert ph.phi(dur.mean() / 2) == pytest.approx([0.5, 0.5])
    ph = study.multi_phase(G.GolfConfig(phase_basis="durations", phase_width=1.0), dur)
    assert ph.width == 1.0 and ph.span == pytest.approx(dur.mean())


def test_alignment_measures_the_top_of_the_backswing():
    d = G.make_putts(G.PuttingConfig(n_putters=2, strokes_per_putter=5, n_train=6), rng=0)
    m = ProMP(3, n_basis=8).fit(d.train(), d.dt, max_iter=3, calibrate=False)
    al = study.alignment(m, d)
    tr = d.train_idx
    z_top = d.top_row[tr] / (d.lengths[tr] - 1)  # z = t / T under one phase parameter
    assert al["z_top_sd"] == pytest.approx(np.std(z_top), rel=1e-9) and "corr_alpha1_back_rate" not in al


def test_diagnose_separates_timing_from_shape():
    from handover_sim.experiments.golf.diagnose import diagnose_seed

    r = diagnose_seed(0)
    # the true duration removes the timing error, so the one-parameter error must drop
    assert r["one_rms_cm"]["true_duration"] < r["one_rms_cm"]["estimated_phase"]
    # the affine rule is fitted by least squares on the training strokes; on the test strokes it may
    # lose to the proportional one, but both are finite, positive times
    assert all(0 < v < 1e3 for v in r["down_rms_ms"].values())
    for basis in ("t_max", "durations"):
        assert 0 <= r["z_top_sd"][basis]["em"] < 1 and r["z_top_sd"][basis]["em_iterations"] >= 1
