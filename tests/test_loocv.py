"""A reduced leave-one-out evaluation in physics: the online policy takes the cup, the fixed-phase
baseline loses at the extreme speeds, a fold is deterministic, the JSON has its schema."""

import dataclasses
import json

import numpy as np
import pytest

from handover_sim.experiments.handover import SCHEMA, LoocvConfig, run_fold, run_loocv, write_results
from handover_sim.experiments.handover.report import rounded


@pytest.fixture(scope="module")
def demos_path(tmp_path_factory, seed0_demos12):
    path = tmp_path_factory.mktemp("demos") / "demos.npz"
    seed0_demos12.save(path)
    return path


@pytest.fixture(scope="module")
def extreme_folds(demos_path):
    from handover_sim.demos import DemoSet

    ds = DemoSet.load(demos_path)
    # the second fastest and second slowest: in leave-one-out the very fastest and slowest lie
    # outside the other demos' range of phases (the README reports what that costs)
    order = np.argsort([x.duration for x in ds], kind="stable")
    return ds, int(order[1]), int(order[-2])


# the joint representation with its corrections (the ProMP alone, and the task representation, are
# tests/test_policy_task.py)
# (all four methods of the comparison: the worker test below compares each one's records)
CFG = LoocvConfig(methods=("online-paper", "online-continuous", "time-aligned", "fixed-phase"), representation="joint",
                  terminal_correction=True)


@pytest.fixture(scope="module")
def fold_results(extreme_folds):
    ds, fast, slow = extreme_folds
    return {f: run_fold(ds, f, CFG) for f in (fast, slow)}


def _assert_same_records(a, b):
    # Bit for bit, floats included: a fold gives the same records in this process (where scipy's
    # OpenBLAS was loaded long ago) and in a fresh worker process. A BLAS library left
    # multi-threaded in one of them changes the last bits, which the closed loop amplifies to
    # different outcomes.
    for ra, rb in zip(a, b, strict=True):
        assert ra.keys() == rb.keys()
        for k in ra:
            assert ra[k] == rb[k], k


def _rec(res, method):
    return next(r for r in res.records if r["method"] == method)


def test_online_policy_takes_the_cup_at_a_fast_and_a_slow_speed(fold_results):
    for fold, res in fold_results.items():
        r = _rec(res, "online-continuous")
        assert r["outcome"] == "success", (fold, r["outcome"], r["detail"])
        assert r["max_velocity_ratio"] <= 1.0


def test_online_beats_fixed_phase_on_a_fast_and_a_slow_demo(fold_results):
    for fold, res in fold_results.items():
        on, fx = _rec(res, "online-continuous"), _rec(res, "fixed-phase")
        # the fixed phase's decision prediction is conditioned with the wrong speed
        assert on["pred_joint_rms"] < fx["pred_joint_rms"], fold
        assert on["alpha_rel_error"] < fx["alpha_rel_error"], fold


def test_a_fold_is_deterministic_and_a_method_draws_alike_whatever_runs_beside_it(extreme_folds, fold_results):
    # the methods listed the other way round: each method's seeds follow its name, not its place in
    # the list (with seeds by place the two methods would swap streams and their records differ)
    ds, fast, _ = extreme_folds
    again = run_fold(ds, fast, dataclasses.replace(CFG, methods=CFG.methods[::-1]))
    assert [r["method"] for r in again.records] == list(CFG.methods[::-1])
    _assert_same_records(again.records[::-1], fold_results[fast].records)


def test_the_fit_key_tells_apart_exactly_what_changes_the_fit():
    # the conditions of a fold share its model (loocv's and the sweep's fold-major jobs) when their
    # keys agree: the stress conditions other than noise_1cm, the methods and their sample counts
    # must agree; the seed, the model's settings and the sensor noise must not
    from handover_sim.experiments.handover.folds import fit_key

    for om in ("calibrated", "hand-set"):
        base = LoocvConfig(observation_model=om)
        alike = [dataclasses.replace(base, condition=c)
                 for c in ("pause", "speed_change", "occlusion_30pct", "duration_outside_30pct")]
        alike += [dataclasses.replace(base, methods=("online-tracker",), tracker_particles=16, continuous_samples=5,
                                      paper_samples=7, terminal_correction=True)]
        assert {fit_key(c) for c in alike} == {fit_key(base)}
        other = [dataclasses.replace(base, **kv) for kv in (
            {"condition": "noise_1cm"}, {"seed": 1}, {"representation": "joint"}, {"n_basis": 10}, {"refine": 0},
            {"em_iters": 3}, {"n_folds": 5}, {"obs_noise_std": 0.002}, {"phase_prior_scale": 2.0},
            {"observe_distance": 0.4}, {"calibrate_refit": "search"},
            {"observation_model": "hand-set" if om == "calibrated" else "calibrated"})]
        if om == "hand-set":  # the calibrated model learns its prior strength
            other.append(dataclasses.replace(base, model_cov_prior=0.5))
        assert len({fit_key(c) for c in [base, *other]}) == len(other) + 1


def test_the_model_cache_keeps_a_training_sets_models_and_forgets_the_previous_set(demos_path, monkeypatch):
    # K-fold with the stress conditions: the demos of a block and the conditions of a demo share
    # one model per fit key (noise_1cm its own), and the next block's first fit drops the old ones
    import handover_sim.policy as policy
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import fold_setup

    fits = []
    monkeypatch.setattr(policy, "fit_interaction_model", lambda *a, **k: fits.append(1) or object())
    ds = DemoSet.load(demos_path)  # 12 demos: 4 blocks of 3
    k4 = LoocvConfig(n_folds=4)
    configs = [k4, dataclasses.replace(k4, condition="noise_1cm"), dataclasses.replace(k4, condition="pause")]
    cache = {}
    models = {(fold, c.condition): fold_setup(ds, fold, c, model_cache=cache)[2] for fold in (0, 1, 2) for c in configs}
    assert len(fits) == 2 and len(cache) == 2
    assert models[2, "pause"] is models[0, "nominal"] and models[1, "noise_1cm"] is not models[1, "nominal"]
    assert fold_setup(ds, 3, k4, model_cache=cache)[2] is not models[0, "nominal"]
    assert len(fits) == 3 and len(cache) == 1


def test_the_calibration_refit_reaches_the_fit_and_a_wrong_name_is_refused(demos_path, monkeypatch):
    import handover_sim.policy as policy
    from handover_sim.demos import DemoSet
    from handover_sim.errors import UnknownNameError
    from handover_sim.experiments.handover import fold_setup
    from handover_sim.policy.model import CALIBRATION_REFIT

    seen = []
    monkeypatch.setattr(policy, "fit_interaction_model", lambda *a, **k: seen.append(k.get("calibrate_refit")))
    ds = DemoSet.load(demos_path)
    for refit in ("search", "calibrated"):
        fold_setup(ds, 0, LoocvConfig(calibrate_refit=refit))
    assert seen == ["search", "calibrated"] and LoocvConfig().calibrate_refit == CALIBRATION_REFIT
    with pytest.raises(UnknownNameError, match="calibration refit 'always'"):
        LoocvConfig(calibrate_refit="always")


def test_json_schema_and_worker_independence(demos_path, extreme_folds, fold_results, tmp_path):
    # the fixture ran the folds in this process, run_loocv(workers=2) runs them in two fresh worker
    # processes: the online policies (phase sampling, resampling, re-planning) and the model's
    # calibration (two per-demo threads here, one in a worker) must give the same records bit for bit
    _, fast, slow = extreme_folds
    b = run_loocv(demos_path, CFG, folds=[fast, slow], workers=2, progress=False)
    _assert_same_records(b["folds"], [r for f in sorted((fast, slow)) for r in fold_results[f].records])
    paths = write_results(b, tmp_path)
    doc = json.loads(paths["json"].read_text())
    assert doc["schema"] == SCHEMA
    assert set(doc) == {"schema", "config", "demos", "folds", "models", "summary"}
    # one observation-model record per fold, the fold's own model's (calibrated, the default here)
    assert [m["fold"] for m in doc["models"]] == sorted((fast, slow))
    for m in doc["models"]:  # the workers' models are this process's (rounded as the file rounds)
        assert m == rounded(fold_results[m["fold"]].model)
        assert m["calibrated"] and len(m["wrist_noise_mm"]) == 3
        assert min(m["wrist_noise_mm"]) >= 1000 * CFG.obs_noise_std * (1 - 1e-6)  # the sensor's floor
    assert doc["config"]["methods"] == list(CFG.methods)
    assert doc["config"]["representation"] == "joint" and doc["config"]["terminal_correction"] is True
    rec = doc["folds"][0]
    for key in ("fold", "method", "outcome", "success", "joint_rms", "grasp_error", "timing_error",
                "alpha_rel_error", "coverage", "pred_joint_rms", "max_velocity_ratio", "ik_lag_steps",
                "ik_max_residual", "ik_limit_steps"):
        assert key in rec
    assert all(doc["summary"][m]["n"] == 2 for m in doc["config"]["methods"])
    assert paths["csv"].read_text().splitlines()[0].startswith("fold,method")


def test_posterior_snapshot_pairs_each_update_with_its_own_samples():
    from handover_sim.experiments.handover.figures import posterior_snapshot

    hist = [(0.0, np.array([0.3, 0.1, 0.2]), np.array([0.5, 0.2, 0.3])),
            (0.5, np.array([0.25, 0.27, 0.26]), np.array([0.1, 0.6, 0.3]))]  # resampled
    a, w = posterior_snapshot(hist, 0.4)
    assert np.array_equal(a, [0.25, 0.26, 0.27]) and np.array_equal(w, [0.1, 0.3, 0.6])
    a, w = posterior_snapshot(hist, 0.1)
    assert np.array_equal(a, [0.1, 0.2, 0.3]) and np.array_equal(w, [0.2, 0.3, 0.5])


def test_a_hand_set_folds_model_record_gives_the_values_set_by_hand(demos_path):
    # loocv.json's "models" entry of a hand-set fold: the wrist noise and prior strength it was
    # given (3 mm, cov_prior 1e-3), no calibration record
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import fold_setup
    from handover_sim.experiments.handover.folds import model_record

    cfg = LoocvConfig(observation_model="hand-set")
    model = fold_setup(DemoSet.load(demos_path), 0, cfg)[2]
    rec = model_record(model, 0)
    assert rec["fold"] == 0 and rec["calibrated"] is False
    np.testing.assert_allclose(rec["wrist_noise_mm"], [1000 * cfg.model_wrist_noise] * 3, rtol=1e-12)
    assert rec["prior_strength"] == cfg.model_cov_prior
    assert rec["calibration_edge"] == [] and rec["spread_raised"] == []


def test_the_figures_and_the_video_of_a_fold_replay_its_episode(extreme_folds, fold_results, tmp_path, capsys):
    # `handover-sim run`'s figures and video (joint representation: the video's predicted path
    # through forward kinematics). The video runs the fold's continuous episode again, rendering
    # it: drawing the plan's path must not disturb the policy, so the episode ends as the LOOCV's did.
    import imageio.v2 as iio

    from handover_sim.experiments.handover.figures import plot_fig7, plot_phase_posterior, render_fold_video

    ds, _, slow = extreme_folds
    res = run_fold(ds, slow, CFG, keep_artifacts=True)
    _assert_same_records(res.records, fold_results[slow].records)  # keeping the artifacts changes nothing
    art = res.artifacts
    for p in (plot_fig7(art, tmp_path / "fig7.png"), plot_phase_posterior(art, tmp_path / "post.png")):
        assert p.stat().st_size > 10_000 and iio.imread(p).ndim == 3
    capsys.readouterr()
    every = 20
    path = render_fold_video(art, tmp_path / "v.mp4", config=CFG, width=160, height=128, every=every)
    out = capsys.readouterr().out
    rec = _rec(res, "online-continuous")
    assert out.startswith(f"video fold {slow} (online-continuous): {rec['outcome']}")
    frames = iio.mimread(path)
    steps = art.episodes["online-continuous"].result.t.shape[0]
    assert len(frames) == -(-steps // every) and frames[0].shape == (128, 160, 3)
    assert not list(tmp_path.glob(".*tmp*"))  # written under a temporary name, then renamed
