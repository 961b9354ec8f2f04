"""The sweep: a task equals the LOOCV fold, the process pool and Ray give byte-identical summaries,
a killed sweep resumes to the same result, a failing task is recorded while the others finish, and
the summary's statistics (Wilson, cluster bootstrap, paired differences) on known inputs."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from handover_sim.demos import make_demos
from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments import sweep_report
from handover_sim.experiments.handover import LoocvConfig, run_loocv, write_results
from handover_sim.experiments.sweep import (SweepConfig, SweepConfigMismatchError, fold_records, run_sweep,
                                            tasks_of)

N_DEMOS = 8
# the sweep's mechanics do not depend on the observation model: the hand-set one (no calibration
# per fold) keeps these tests quick; tests/test_policy_task.py runs folds of the default
HS = {"observation_model": "hand-set"}
CFG = SweepConfig(seeds=(0,), methods=("online-continuous", "fixed-phase"), folds=(0, 1), n_demos=N_DEMOS, **HS)
SUMMARY_FILES = ("summary.json", "summary.csv", "paired.csv", "summary.txt")


@pytest.fixture(scope="module")
def demo_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("sweep_demos") / "seed_0.npz"
    make_demos(n=N_DEMOS, seed=0, progress=False).save(path)
    return path


def _new_sweep_dir(base: Path, name: str, demo_file: Path) -> Path:
    d = base / name
    (d / "demos").mkdir(parents=True)
    shutil.copy(demo_file, d / "demos" / "seed_0.npz")  # the same set a sweep would make
    return d


def _task_files(d: Path) -> dict[str, dict]:
    out = {}
    for p in sorted((d / "tasks").glob("seed*.json")):
        rec = json.loads(p.read_text())
        rec.pop("wall_s"), rec.pop("cpu_s")
        out[p.name] = rec
    return out


@pytest.fixture(scope="module")
def reference(tmp_path_factory, demo_file):
    d = _new_sweep_dir(tmp_path_factory.mktemp("sweep"), "process", demo_file)
    summary = run_sweep(CFG, d, executor="process", workers=2, progress=False)
    return d, summary


def test_sweep_task_equals_the_loocv_fold(reference, demo_file, tmp_path):
    d, summary = reference
    assert summary["n_failed_tasks"] == 0 and summary["n_tasks"] == 2
    task = json.loads((d / "tasks" / "seed0_nominal_fold00.json").read_text())
    cfg = LoocvConfig(seed=0, methods=CFG.methods, representation=CFG.representation,
                      terminal_correction=CFG.terminal_correction, observation_model=CFG.observation_model)
    loocv = run_loocv(demo_file, cfg, folds=[0], workers=1, progress=False)
    assert task["records"] == loocv["folds"]  # every float, bit for bit
    assert task["loocv_config"] == json.loads(json.dumps(loocv["config"]))
    assert task["model"] == loocv["models"][0] and task["model"]["fold"] == 0  # loocv.json's "models" entry
    # the summary gives the folds' observation models per condition, from the task files
    m = summary["models"]["nominal"]
    assert (m["n_folds"], m["calibrated"]) == (2, 0)  # the hand-set model of CFG
    assert m["wrist_noise_mm"] == [1000 * LoocvConfig().model_wrist_noise] * 2
    assert "nominal: observation model (hand-set, 2 folds)" in (d / "summary.txt").read_text()
    paths = write_results(loocv, tmp_path)
    assert json.loads(paths["json"].read_text())["folds"] == sweep_report._rounded(task["records"])


def test_process_pool_and_ray_give_byte_identical_summaries(reference, demo_file, tmp_path, monkeypatch):
    pytest.importorskip("ray", reason='ray is not installed (pip install "handover_sim[ray]")')
    monkeypatch.delenv("RAY_ADDRESS", raising=False)  # a local Ray with 2 CPUs
    ref_dir, _ = reference
    d = _new_sweep_dir(tmp_path, "ray", demo_file)
    run_sweep(CFG, d, executor="ray", workers=2, progress=False)
    for name in SUMMARY_FILES:
        assert (d / name).read_bytes() == (ref_dir / name).read_bytes(), name
    assert _task_files(d) == _task_files(ref_dir)
    assert json.loads((d / "sweep_run.json").read_text())["executor"] == "ray"


@pytest.mark.slow
def test_a_killed_sweep_resumes_to_the_same_result(reference, demo_file, tmp_path):
    ref_dir, _ = reference
    d = _new_sweep_dir(tmp_path, "killed", demo_file)
    cmd = [sys.executable, "-m", "handover_sim.cli", "sweep", "--seeds", "0", "--n-demos", str(N_DEMOS),
           "--folds", "0", "1", "--methods", *CFG.methods, "--observation-model", CFG.observation_model,
           "--workers", "1", "--out", str(d), "--quiet"]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            env={**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")})
    deadline = time.monotonic() + 600
    try:
        while not list((d / "tasks").glob("seed*.json")):
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "no task finished in 600 s"
            time.sleep(0.05)
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and its pool's worker processes
        proc.wait()
    # one worker, two tasks: the second was in flight when the first one's file appeared
    assert len(list((d / "tasks").glob("seed*.json"))) == 1
    assert not (d / "summary.json").exists()
    first = json.loads(next((d / "tasks").glob("seed*.json")).read_text())
    assert first["status"] == "ok", first["error"]
    # (the atomic write's temporary name starts with a dot; a killed writer can leave one behind)
    run_sweep(CFG, d, executor="process", workers=1, progress=False)
    assert not list((d / "tasks").glob(".*"))
    run = json.loads((d / "sweep_run.json").read_text())
    assert (run["tasks_skipped"], run["tasks_run"]) == (1, 1)
    for name in SUMMARY_FILES:
        assert (d / name).read_bytes() == (ref_dir / name).read_bytes(), name
    assert _task_files(d) == _task_files(ref_dir)


def test_the_conditions_of_a_fold_share_one_fit_and_give_the_records_of_separate_runs(reference, demo_file,
                                                                                     monkeypatch):
    # a sweep job runs a fold's conditions one after the other in one worker, through fold_records'
    # model cache: the second condition reuses the model the first one's episodes ran with, and its
    # records must be those of a fresh fit, bit for bit (a policy that changed the model would show)
    import handover_sim.policy as policy
    from handover_sim.demos import DemoSet
    from handover_sim.experiments import sweep

    fits = []
    real = policy.fit_interaction_model
    monkeypatch.setattr(policy, "fit_interaction_model", lambda *a, **k: fits.append(1) or real(*a, **k))
    monkeypatch.setattr(sweep, "_FIT_CACHE", {})
    ds = DemoSet.load(demo_file)
    kw = dict(seed=0, methods=CFG.methods, refine=CFG.refine, phase_prior_scale=CFG.phase_prior_scale, **HS)
    nominal, _, m_nominal = fold_records(ds, 0, condition="nominal", **kw)
    pause, _, m_pause = fold_records(ds, 0, condition="pause", **kw)
    assert len(fits) == 1
    ref_dir, _ = reference
    assert nominal == json.loads((ref_dir / "tasks" / "seed0_nominal_fold00.json").read_text())["records"]
    sweep._FIT_CACHE.clear()
    fresh, _, m_fresh = fold_records(ds, 0, condition="pause", **kw)
    assert len(fits) == 2
    assert pause == fresh
    assert m_nominal == m_pause == m_fresh  # one model, recorded with each condition


def failing_runner(demos, fold, **kw):
    """The real fold runner, except that fold 1 raises (sent to the pool's workers by name)."""
    if fold == 1:
        raise RuntimeError("injected failure in fold 1")
    return fold_records(demos, fold, **kw)


def test_a_failing_task_is_recorded_and_the_others_finish(reference, demo_file, tmp_path):
    ref_dir, _ = reference
    d = _new_sweep_dir(tmp_path, "failing", demo_file)
    s = run_sweep(CFG, d, executor="process", workers=2, progress=False, runner=failing_runner)
    assert s["n_failed_tasks"] == 1
    assert s["failed_tasks"] == [{"id": "seed0_nominal_fold01", "error_type": "RuntimeError",
                                  "message": "injected failure in fold 1"}]
    rec = json.loads((d / "tasks" / "seed0_nominal_fold01.json").read_text())
    assert rec["status"] == "failed" and "injected failure" in rec["error"]["traceback"] and rec["model"] is None
    ok = json.loads((d / "tasks" / "seed0_nominal_fold00.json").read_text())
    assert ok["status"] == "ok" and len(ok["records"]) == 2
    assert all(c["n_episodes"] == 1 for c in s["cells"])  # fold 0 only
    assert "1 failed task(s)" in (d / "summary.txt").read_text()
    # a rerun keeps the finished task and retries the failed one
    run_sweep(CFG, d, executor="process", workers=1, progress=False)
    assert json.loads((d / "sweep_run.json").read_text())["tasks_run"] == 1
    assert (d / "summary.json").read_bytes() == (ref_dir / "summary.json").read_bytes()


def records_only_runner(demos, fold, **kw):
    """A runner of the earlier signature: (records, config) without the model record."""
    return fold_records(demos, fold, **kw)[:2]


def test_a_runner_without_the_model_record_still_runs(reference, demo_file, tmp_path):
    # its task files say "model": null and the summary has no model ranges; the records are the same
    d = _new_sweep_dir(tmp_path, "no_model", demo_file)
    s = run_sweep(CFG, d, executor="process", workers=1, progress=False, runner=records_only_runner)
    assert s["n_failed_tasks"] == 0 and s["models"] == {}
    assert s["cells"] == reference[1]["cells"]
    assert all(rec["model"] is None for rec in _task_files(d).values())
    assert "observation model" not in (d / "summary.txt").read_text()


def test_ray_is_not_imported_by_the_core():
    code = ("import sys; import handover_sim.cli, handover_sim.experiments.sweep, "
            "handover_sim.experiments.sweep_report; sys.exit('ray' in sys.modules)")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 0


def test_ray_executor_without_ray_is_a_named_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError
    cfg = SweepConfig(seeds=(0,), methods=("fixed-phase",), folds=(0,), n_demos=N_DEMOS, **HS)
    with pytest.raises(InvalidInputError, match=r"handover_sim\[ray\]"):
        run_sweep(cfg, tmp_path, executor="ray", workers=1, progress=False)


def test_bad_grids_are_named_errors(tmp_path):
    with pytest.raises(UnknownNameError, match="online-paper"):
        SweepConfig(methods=("online",))
    with pytest.raises(UnknownNameError, match="pause"):
        SweepConfig(conditions=("stopped",))
    with pytest.raises(InvalidInputError, match=r"\[0, 8\)"):
        SweepConfig(folds=(8,), n_demos=8)
    with pytest.raises(UnknownNameError, match="process"):
        run_sweep(SweepConfig(), tmp_path, executor="dask")
    # methods and conditions in canonical order: the fold runner seeds a method by its index
    c = SweepConfig(methods=("fixed-phase", "online-paper"), conditions=("pause", "nominal"), seeds=(2, 1, 2))
    assert c.methods == ("online-paper", "fixed-phase") and c.conditions == ("nominal", "pause")
    assert c.seeds == (1, 2) and len(tasks_of(c)) == 2 * 2 * 22


def test_a_folder_of_another_sweep_is_refused(tmp_path):
    cfg = SweepConfig(seeds=(0,), methods=("fixed-phase",), folds=(0,), n_demos=N_DEMOS, **HS)
    t = tasks_of(cfg)[0]
    (tmp_path / "tasks").mkdir()
    (tmp_path / "tasks" / f"{t.id}.json").write_text(json.dumps(
        {"status": "ok", "settings": {"n_demos": N_DEMOS, "methods": ["fixed-phase"], "refine": 0,
                                      "phase_prior_scale": 1.0}}))
    with pytest.raises(SweepConfigMismatchError, match="another --out"):
        run_sweep(cfg, tmp_path, progress=False)


def test_task_files_from_before_the_observation_model_setting_count_as_hand_set(reference, tmp_path):
    """A finished task file without the setting was made hand-set: a hand-set sweep reuses it (the
    summary is unchanged, no task reruns), a calibrated sweep refuses the folder."""
    d = tmp_path / "old"
    shutil.copytree(reference[0], d)
    for p in (d / "tasks").glob("seed*.json"):
        rec = json.loads(p.read_text())
        assert rec["settings"].pop("observation_model") == "hand-set"
        p.write_text(json.dumps(rec))
    for name in SUMMARY_FILES:
        (d / name).unlink()
    run_sweep(CFG, d, executor="process", workers=1, progress=False)
    run = json.loads((d / "sweep_run.json").read_text())
    assert (run["tasks_skipped"], run["tasks_run"]) == (2, 0)
    for name in SUMMARY_FILES:
        assert (d / name).read_bytes() == (reference[0] / name).read_bytes(), name
    cal = SweepConfig(seeds=CFG.seeds, methods=CFG.methods, folds=CFG.folds, n_demos=N_DEMOS,
                      observation_model="calibrated")
    with pytest.raises(SweepConfigMismatchError, match="calibrated"):
        run_sweep(cal, d, progress=False)
    with pytest.raises(UnknownNameError, match="hand-set"):
        SweepConfig(observation_model="learned")


def test_a_demo_set_of_another_generator_version_is_refused(demo_file, tmp_path):
    from handover_sim.demos import DemoSet

    ds = DemoSet.load(demo_file)
    old = DemoSet(list(ds), scene_version=ds.scene_version, rejected=ds.rejected, config=ds.config,
                  generator_version=ds.provenance["generator_version"] - 1)
    (tmp_path / "demos").mkdir()
    old.save(tmp_path / "demos" / "seed_0.npz")
    cfg = SweepConfig(seeds=(0,), methods=("fixed-phase",), folds=(0,), n_demos=N_DEMOS, **HS)
    with pytest.raises(SweepConfigMismatchError, match="generator_version"):
        run_sweep(cfg, tmp_path, progress=False)


def test_wilson_interval_known_values():
    # 0/2: the upper limit is z^2 / (n + z^2)
    lo, hi = sweep_report.wilson_interval(0, 2)
    z2 = 1.959963984540054 ** 2
    assert lo == 0.0 and hi == pytest.approx(z2 / (2 + z2), rel=1e-12)
    # against scipy's implementation (without continuity correction)
    from scipy.stats import binomtest

    for k, n in ((19, 22), (14, 22), (22, 22), (1, 220)):
        ref = binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
        assert sweep_report.wilson_interval(k, n) == pytest.approx((ref.low, ref.high), abs=1e-12)
    assert sweep_report.wilson_interval(0, 0) is None


def test_cluster_bootstrap_resamples_demo_sets():
    # two equal-size sets at rates 0.5 and 1.0: a resample pools (0.5, 0.5), a mix or (1, 1), with
    # probabilities 1/4, 1/2, 1/4, so the 2.5 and 97.5 percentiles are 0.5 and 1.0
    assert sweep_report.cluster_bootstrap(np.array([11, 22]), np.array([22, 22])) == (0.5, 1.0)
    # every set at the same rate: the interval collapses (why the Wilson interval is given beside it)
    assert sweep_report.cluster_bootstrap(np.array([22, 22, 22]), np.array([22, 22, 22])) == (1.0, 1.0)
    assert sweep_report.cluster_bootstrap(np.array([3]), np.array([4])) is None


def _fake_task(seed, fold, succ):
    return {"status": "ok", "task": {"id": f"s{seed}f{fold}", "seed": seed, "condition": "nominal", "fold": fold},
            "loocv_config": {"x": 1}, "wall_s": 0.0,
            "records": [{"method": m, "success": s, "outcome": "success" if s else "timeout"}
                        for m, s in succ.items()]}


def test_summary_counts_and_paired_differences():
    cfg = SweepConfig(seeds=(0, 1), methods=("online-paper", "fixed-phase"), folds=(0, 1, 2), n_demos=3, **HS)
    a, b = "online-paper", "fixed-phase"
    tasks = [_fake_task(0, 0, {a: True, b: True}), _fake_task(0, 1, {a: True, b: False}),
             _fake_task(0, 2, {a: True, b: False}), _fake_task(1, 0, {a: False, b: True}),
             _fake_task(1, 1, {a: True, b: False}),
             {"status": "failed", "task": {"id": "s1f2", "seed": 1, "condition": "nominal", "fold": 2},
              "records": [], "loocv_config": None, "wall_s": 0.0,
              "error": {"type": "RuntimeError", "message": "boom", "traceback": ""}}]
    s = sweep_report.summarize(cfg, tasks)
    ca, cb = s["cells"]
    assert (ca["successes"], ca["n_episodes"], ca["per_seed"]) == (4, 5, {"0": [3, 3], "1": [1, 2]})
    assert (cb["successes"], cb["n_episodes"], cb["outcomes"]) == (2, 5, {"success": 2, "timeout": 3})
    p = s["paired"][0]
    assert (p["a"], p["b"], p["n_pairs"], p["a_only"], p["b_only"]) == (a, b, 5, 3, 1)
    assert p["mean_diff"] == pytest.approx(0.4)
    assert p["mcnemar_p"] == pytest.approx(0.625)  # 2 * P(X <= 1), X ~ Bin(4, 1/2) = 2 * 5/16
    assert s["n_failed_tasks"] == 1 and s["failed_tasks"][0]["id"] == "s1f2"
    assert s["schema"] == "handover_sim.sweep/1" and s["config"]["seeds"] == [0, 1]
