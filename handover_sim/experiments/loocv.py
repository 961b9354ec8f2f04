"""Leave-one-out closed-loop evaluation of the handover policies (paper Sec. IV-A.2, Fig. 6-7).

For each fold i of the K demonstrations, an interaction ProMP is learned by EM from the other K-1,
the human replays demonstration i's motion in physics, and every policy of
:data:`handover_sim.policy.POLICY_NAMES` runs the handover in closed loop (``run_episode``): the
robot really has to take the cup from the human's hand. The taught joint trajectory of demo i is
the ground truth of the metrics.

Per fold and method (``folds`` in the JSON):

- ``outcome``: success or the failure kind (see :mod:`handover_sim.sim.episode`);
- ``joint_rms``: RMS (rad) over the approach, ``t in [0, T_i]`` and the 7 joints, of the measured
  joints minus the taught ones;
- ``pred_joint_rms``: the same for the mean of the prediction made at the decision (50 cm);
- ``grasp_error``: distance (m) of the grasp site from the cup grasp point when the gripper was
  commanded closed;
- ``timing_error``: close command time minus the human's arrival time (s; > 0 is late);
- ``alpha_rel_error``: |posterior-mean alpha - true alpha| / true alpha at the decision (the first
  prediction with 50 cm of wrist motion observed);
- ``coverage``: fraction of the taught joint values (all joints, t in [0, T_i]) inside the decision
  prediction's mean +- 2 sigma;
- ``max_velocity_ratio``, ``limit_clips``: peak |qd| / limit, control steps rate-limited;
- ``correction_start_distance``: grasp site to cup estimate (m) when the terminal correction
  began (predicted phase 0.85): how far the ProMP alone brought the gripper.

Wall-clock figures (policy time per update) go to ``loocv_timing.json``, not to ``loocv.json``.
The metrics in ``loocv.json`` are rounded to 6 significant digits (for reading; the records are
bit-identical for any number of workers: every fold runs with one BLAS thread in each of the two
OpenBLAS libraries numpy and scipy bring, see :func:`run_fold`).
"""

from __future__ import annotations

import csv
import io
import json
import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.errors import InvalidInputError

__all__ = [
    "LoocvConfig",
    "STRESS_CONDITIONS",
    "run_loocv",
    "run_fold",
    "summarize",
    "write_results",
    "run_loocv_cli",
    "run_main",
    "SCHEMA",
]

SCHEMA = "handover_sim.loocv/1"
STRESS_CONDITIONS = ("nominal", "noise_1cm", "occlusion_30pct", "duration_outside_30pct", "pause")


@dataclass(frozen=True)
class LoocvConfig:
    """Settings of the leave-one-out evaluation (written into every results file).

    Attributes
    ----------
    methods : tuple of str
        Policies to evaluate (names from ``POLICY_NAMES``).
    seed : int
        Seed of observation noise and phase sampling; fold i, method j use a seed derived from it.
    n_basis : int
        Basis functions per DoF of the interaction ProMP.
    method : str
        ProMP learning method ("em" or "lstsq").
    em_iters : int
        EM iterations. On the development demo set (seed 1) the held-out predictions after 3, 10
        and 30 iterations agree to 1e-3 rad; 5 keeps a fold's fit at a few seconds.
    observe_distance : float
        Wrist displacement (m) after which the paper-mode, time-aligned and fixed-phase policies
        decide; also where the decision metrics are taken (the paper's 50 cm).
    paper_samples, continuous_samples : int
        Phase samples of the paper mode (15, as in the paper) and of the continuous mode.
    obs_noise_std : float
        Motion-capture noise of the wrist observation, m (the "noise_1cm" condition uses 0.01).
    model_wrist_noise : float
        Wrist observation noise std the interaction ProMP assumes, m; the model uses
        ``max(model_wrist_noise, sensor noise)``: the robot knows its sensor's noise, so under 1 cm
        noise its model (and the evidence threshold calibrated with it) assumes 1 cm.
    phase_prior_scale : float
        Factor on the phase prior's std before sampling (see ``fit_interaction_model``).
    refine : int
        Rounds of importance resampling of the phase in the online policies and the evidence
        calibration (see ``OnlinePhasePolicy``); 0 samples the prior only, as the paper does.
    condition : str
        One of :data:`STRESS_CONDITIONS` ("nominal" is the plain LOOCV).
    """

    methods: tuple[str, ...] = ("online-paper", "online-continuous", "time-aligned", "fixed-phase")
    seed: int = 0
    n_basis: int = 20
    method: str = "em"
    em_iters: int = 5
    observe_distance: float = 0.5
    paper_samples: int = 15
    continuous_samples: int = 20
    obs_noise_std: float = 0.001
    model_wrist_noise: float = 0.003
    phase_prior_scale: float = 1.0
    refine: int = 4
    condition: str = "nominal"


def _fold_seed(seed: int, fold: int, j: int) -> int:
    return int(np.random.SeedSequence([seed, fold, j]).generate_state(1)[0])


def _test_motion(demo, condition: str, durations: np.ndarray, fold: int):
    """The human motion of the test fold under a stress condition (and its occlusion window)."""
    from handover_sim.sim.human import HumanMotion

    d = dict(demo.motion)
    occlusion = None
    if condition == "duration_outside_30pct":
        lo, hi = float(durations.min()), float(durations.max())
        d["duration"] = 0.7 * lo if fold % 2 == 0 else 1.3 * hi
    elif condition == "pause":
        d["pause_at"], d["pause_s"] = 0.5, 1.0
    motion = HumanMotion(**d)
    if condition == "occlusion_30pct":
        # 30% of the observation window (start to 50 cm of wrist motion) occluded, in its middle
        t = motion.times(0.01)
        w = motion.wrist(t)
        t50 = t[np.argmax(np.linalg.norm(w - w[0], axis=1) >= 0.5)]
        occlusion = (0.35 * t50, 0.65 * t50)
    return motion, occlusion


def run_fold(demos, fold: int, config: LoocvConfig, *, keep_artifacts: bool = False) -> dict[str, Any]:
    """Train on all demos but ``fold``, run every method on the held-out one.

    Runs with one BLAS thread (threadpoolctl, restored afterwards): the ProMP core works on many
    small matrices, for which OpenBLAS's threads cost more than they give, and folds run in
    parallel processes.

    Returns
    -------
    dict
        ``records`` (list of per-method metric dicts, JSON-ready), ``timing`` (per-method median
        policy ms) and, with ``keep_artifacts``, ``artifacts`` (predictions and logs for figures).
    """
    import importlib

    from threadpoolctl import threadpool_limits

    importlib.import_module("scipy.linalg")  # loads scipy's own OpenBLAS before the limit is set

    # threadpoolctl limits only the BLAS libraries loaded when the block is entered: scipy brings a
    # second OpenBLAS, which (imported inside the block) would run multi-threaded, and the fold's
    # results would then depend on whether scipy had been imported before (a fresh worker process
    # or not) - in the last bits, which the closed loop amplifies to whole outcomes
    with threadpool_limits(limits=1):
        return _run_fold(demos, fold, config, keep_artifacts=keep_artifacts)


def _run_fold(demos, fold: int, config: LoocvConfig, *, keep_artifacts: bool) -> dict[str, Any]:
    from handover_sim.policy import ROBOT_DIMS
    from handover_sim.sim.episode import EpisodeConfig, run_episode
    from handover_sim.sim.scene import HandoverScene

    scene = HandoverScene()
    train, test, model, motion, occlusion = fold_setup(demos, fold, config, scene=scene)
    ep_cfg = EpisodeConfig(obs_noise_std=sensor_noise(config), occlusion=occlusion)
    alpha_true = 1.0 / motion.t_end
    nominal = config.condition == "nominal"
    q_true = test.q  # (T, 7)
    T = q_true.shape[0]

    records, timing, artifacts = [], {}, {}
    for j, name in enumerate(config.methods):
        policy = fold_policy(name, model, motion, config, fold)
        res = run_episode(scene, motion, policy, config=ep_cfg, rng=_fold_seed(config.seed, fold, 50 + j))
        rec: dict[str, Any] = {
            "fold": fold, "method": name, "condition": config.condition, "outcome": res.outcome,
            "detail": res.detail, "success": res.success, "duration": float(motion.t_end),
            "grasp_error": res.grasp_error,
            "timing_error": None if res.t_close is None else float(res.t_close - motion.t_end),
            "max_velocity_ratio": float(res.max_velocity_ratio), "limit_clips": res.limit_clips,
            "n_plans": int(policy.n_plans_),
            "correction_start_distance": policy.correction_start_error,
        }
        n = min(T, res.q.shape[0])
        rec["joint_rms"] = float(np.sqrt(np.mean((res.q[:n] - q_true[:n]) ** 2))) if nominal and n == T else None
        dec = policy.decision
        if dec is not None:
            pred = dec["prediction"]
            rec["decision_t"] = float(dec["t"])
            rec["alpha_rel_error"] = float(abs(dec["alpha_mean"] - alpha_true) / alpha_true)
            rec["log_evidence_per_coord"] = float(dec["log_evidence_per_coord"])
            if nominal:
                mu, var = _on_grid(pred, T)
                mu, sd = mu[:, list(ROBOT_DIMS)], np.sqrt(var[:, list(ROBOT_DIMS)])
                rec["pred_joint_rms"] = float(np.sqrt(np.mean((mu - q_true) ** 2)))
                rec["coverage"] = float(np.mean(np.abs(q_true - mu) <= 2 * sd))
        for k in ("decision_t", "alpha_rel_error", "log_evidence_per_coord", "pred_joint_rms", "coverage"):
            rec.setdefault(k, None)
        records.append(rec)
        timing[name] = float(np.median(res.policy_ms)) if res.policy_ms.size else None
        if keep_artifacts:
            artifacts[name] = {"result": res, "decision": dec,
                               "history": policy.history_}
    out = {"fold": fold, "records": records, "timing": timing}
    if keep_artifacts:
        artifacts["test_demo"] = test
        artifacts["train_trajectories"] = recorded_trajectories(train, config, fold)
        artifacts["model"] = model
        out["artifacts"] = artifacts
    return out


def fold_setup(demos, fold: int, config: LoocvConfig, *, scene=None):
    """Fold ``fold``: (train demos, test demo, interaction model learned on train, test motion under
    ``config.condition``, its occlusion window or None). ``scene``: a HandoverScene to reuse for
    the forward kinematics of the demos' grasps (its state is left alone); default a new one."""
    from handover_sim.policy import fit_interaction_model

    if not 0 <= fold < len(demos):
        raise InvalidInputError(f"fold must be in [0, {len(demos)}), got {fold}")
    from handover_sim.sim.scene import HandoverScene

    train = [d for i, d in enumerate(demos) if i != fold]
    test = demos[fold]
    scene = HandoverScene() if scene is None else scene  # forward kinematics of the demos' grasps
    model = fit_interaction_model(
        recorded_trajectories(train, config, fold), test.dt,
        cup_offsets=np.array([d.cup_place - d.place for d in train]),
        n_basis=config.n_basis, method=config.method, max_iter=config.em_iters,
        observe_distance=config.observe_distance, rng=_fold_seed(config.seed, fold, 99),
        noise_std=(max(config.model_wrist_noise, sensor_noise(config)), 0.003),
        phase_prior_scale=config.phase_prior_scale, refine=config.refine,
        grasp_rotations=np.array([scene.site_pose_at(d.q[-1])[1] for d in train]),
    )
    motion, occlusion = _test_motion(test, config.condition, np.array([d.duration for d in demos]), fold)
    return train, test, model, motion, occlusion


def sensor_noise(config: LoocvConfig) -> float:
    """Std of the wrist observation noise under ``config.condition``, m."""
    return 0.01 if config.condition == "noise_1cm" else config.obs_noise_std


def fold_policy(name: str, model, motion, config: LoocvConfig, fold: int):
    """The policy ``name`` of fold ``fold``, seeded as in the LOOCV."""
    from handover_sim.policy import make_policy

    j = config.methods.index(name) if name in config.methods else len(config.methods)
    n_samples = config.continuous_samples if name == "online-continuous" else config.paper_samples
    return make_policy(name, model, alpha_true=1.0 / motion.t_end, rng=_fold_seed(config.seed, fold, j),
                       observe_distance=config.observe_distance, n_samples=n_samples,
                       refine=config.refine)


def recorded_trajectories(train, config: LoocvConfig, fold: int) -> list[np.ndarray]:
    """The training demos as the robot recorded them: wrist with motion-capture noise, joints exact.

    The demonstrations store the noise-free wrist; a motion-capture system would have added about
    ``config.obs_noise_std`` of noise, seeded per fold.
    """
    rng = np.random.default_rng(_fold_seed(config.seed, fold, 98))
    out = []
    for d in train:
        x = d.trajectory()
        x[:, :3] += config.obs_noise_std * rng.standard_normal((x.shape[0], 3))
        out.append(x)
    return out


def _on_grid(pred, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction mean and variance on the first T rows (the last row repeated if shorter)."""
    idx = np.minimum(np.arange(T), pred.mean.shape[0] - 1)
    return pred.mean[idx], pred.var[idx]


def _fold_job(args):
    demos_path, fold, config = args
    from handover_sim.demos import DemoSet

    demos = DemoSet.load(demos_path)
    return run_fold(demos, fold, config)


def run_loocv(demos_path: str | os.PathLike, config: LoocvConfig = LoocvConfig(), *,
              folds: list[int] | None = None, workers: int | None = None,
              progress: bool = True) -> dict[str, Any]:
    """Run the LOOCV over the demo set at ``demos_path``; folds in parallel processes.

    Returns
    -------
    dict
        ``{"schema", "config", "demos", "folds": [records sorted by fold, method], "summary",
        "timing"}``. Everything but ``timing`` is a deterministic function of the demo set and
        ``config``.
    """
    from handover_sim.demos import DemoSet

    demos = DemoSet.load(demos_path)
    folds = list(range(len(demos))) if folds is None else sorted(set(int(f) for f in folds))
    for f in folds:
        if not 0 <= f < len(demos):
            raise InvalidInputError(f"fold indices must be in [0, {len(demos)}), got {f}")
    workers = max(1, min(workers or os.cpu_count() or 1, len(folds)))
    jobs = [(str(demos_path), f, config) for f in folds]
    results = []
    bar = _progress(len(jobs), progress, f"LOOCV {config.condition}")
    if workers == 1:
        for job in jobs:
            results.append(_fold_job(job))
            bar.update(1)
    else:
        import multiprocessing as mp

        with ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn")) as ex:
            for r in ex.map(_fold_job, jobs):
                results.append(r)
                bar.update(1)
    bar.close()
    results.sort(key=lambda r: r["fold"])
    records = [rec for r in results for rec in r["records"]]
    timing = {m: [r["timing"][m] for r in results if r["timing"].get(m) is not None] for m in config.methods}
    return {
        "schema": SCHEMA,
        "config": asdict(config),
        "demos": {"path": str(demos_path), "n": len(demos), "scene_version": demos.scene_version},
        "folds": records,
        "summary": summarize(records, config.methods),
        "timing": {m: {"policy_ms_median": float(np.median(v)) if v else None,
                       "per_fold": v} for m, v in timing.items()},
    }


def _progress(total: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, unit="fold")


def _stats(values) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"mean": None, "std": None, "median": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)), "n": int(v.size)}


METRICS = ("joint_rms", "pred_joint_rms", "grasp_error", "timing_error", "alpha_rel_error", "coverage",
           "max_velocity_ratio", "correction_start_distance")


def summarize(records: list[dict], methods) -> dict[str, Any]:
    """Per method: successes, outcome counts, and mean/std/median of every metric."""
    out = {}
    for m in methods:
        rs = [r for r in records if r["method"] == m]
        outcomes: dict[str, int] = {}
        for r in rs:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        out[m] = {"n": len(rs), "successes": sum(r["success"] for r in rs), "outcomes": outcomes}
        for k in METRICS:
            out[m][k] = _stats(r[k] for r in rs)
        te = [abs(r["timing_error"]) for r in rs if r["timing_error"] is not None]
        out[m]["abs_timing_error"] = _stats(te)
    return out


def format_table(result: dict[str, Any]) -> str:
    """The summary as a fixed-width text table (mean +- std per method)."""
    s = result["summary"]
    timing = result.get("timing", {})

    def ms(st, scale=1.0, fmt="{:.3f}"):
        if st["mean"] is None:
            return "-"
        return (fmt + " +- " + fmt).format(st["mean"] * scale, st["std"] * scale)

    head = f"{'method':<18} {'success':>8} {'joint RMS (rad)':>17} {'pred RMS (rad)':>17} " \
           f"{'grasp err (cm)':>15} {'timing err (s)':>16} {'alpha err med':>13} {'coverage':>15} {'ms/update':>9}"
    lines = [f"condition: {result['config']['condition']}", head, "-" * len(head)]
    for m, st in s.items():
        a = st["alpha_rel_error"]["median"]
        t = timing.get(m, {}).get("policy_ms_median")
        lines.append(
            f"{m:<18} {st['successes']:>3}/{st['n']:<4} {ms(st['joint_rms']):>17} {ms(st['pred_joint_rms']):>17} "
            f"{ms(st['grasp_error'], 100, '{:.2f}'):>15} {ms(st['timing_error'], 1, '{:.2f}'):>16} "
            f"{'-' if a is None else f'{100 * a:.1f}%':>13} {ms(st['coverage'], 1, '{:.2f}'):>15} "
            f"{'-' if t is None else f'{t:.2f}':>9}")
        if st["outcomes"].keys() - {"success"}:
            lines.append(f"{'':<18} outcomes: {st['outcomes']}")
    return "\n".join(lines)


def _rounded(obj, sig: int = 6):
    """Floats rounded to ``sig`` significant digits, recursively (for the results JSON)."""
    if isinstance(obj, float):
        return float(f"{obj:.{sig}g}") if np.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: _rounded(v, sig) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v, sig) for v in obj]
    return obj


def _atomic_write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_results(result: dict[str, Any], out_dir: str | os.PathLike, *, stem: str = "loocv") -> dict[str, Path]:
    """Write ``<stem>.json`` (deterministic), ``<stem>_timing.json``, ``<stem>.csv``, ``<stem>.txt``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    # Metrics are rounded to 6 significant digits, for reading (the records themselves are
    # bit-identical whatever the number of workers, see run_fold).
    det = {k: (_rounded(v) if k in ("folds", "summary") else v) for k, v in result.items() if k != "timing"}
    paths = {"json": out / f"{stem}.json", "timing": out / f"{stem}_timing.json",
             "csv": out / f"{stem}.csv", "table": out / f"{stem}.txt"}
    _atomic_write(paths["json"], json.dumps(det, indent=1, sort_keys=True))
    _atomic_write(paths["timing"], json.dumps({"config": result["config"], "timing": result["timing"]}, indent=1))
    buf = io.StringIO()
    cols = ["fold", "method", "condition", "outcome", "success", "duration", *METRICS, "timing_error",
            "decision_t", "log_evidence_per_coord", "limit_clips", "n_plans", "detail"]
    cols = list(dict.fromkeys(cols))
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in result["folds"]:
        w.writerow(r)
    _atomic_write(paths["csv"], buf.getvalue())
    _atomic_write(paths["table"], format_table(result) + "\n")
    return paths


def ensure_demos(path: str | os.PathLike, *, n: int = 22, seed: int = 0, progress: bool = True) -> Path:
    """Reuse the demo set at ``path`` if it loads and has ``n`` demos made with ``seed``; else make it."""
    from handover_sim.demos import DemoSet, make_demos
    from handover_sim.errors import FileFormatError

    path = Path(path)
    if path.exists():
        try:
            ds = DemoSet.load(path)
            if len(ds) == n and getattr(ds, "seed", seed) == seed:
                return path
        except FileFormatError:
            pass
    path.parent.mkdir(parents=True, exist_ok=True)
    make_demos(n=n, seed=seed, progress=progress).save(path)
    return path


def run_loocv_cli(*, out_dir="results/loocv", demos_path=None, seed=0, workers=None, stress=False,
                  folds=None, progress=True, phase_prior_scale: float = 1.0,
                  refine: int = 4) -> dict[str, Any]:
    """``handover-sim loocv``: nominal LOOCV (and the stress conditions), tables printed and written."""
    demos_path = demos_path or ensure_demos("data/demos.npz", progress=progress)
    conditions = STRESS_CONDITIONS if stress else ("nominal",)
    results = {}
    for cond in conditions:
        cfg = LoocvConfig(seed=seed, condition=cond, phase_prior_scale=phase_prior_scale, refine=refine)
        t0 = time.perf_counter()
        res = run_loocv(demos_path, cfg, folds=folds, workers=workers, progress=progress)
        wall = time.perf_counter() - t0
        write_results(res, out_dir, stem="loocv" if cond == "nominal" else f"stress_{cond}")
        print(format_table(res))
        print(f"wall time: {wall:.1f} s ({len(set(r['fold'] for r in res['folds']))} folds, "
              f"{len(cfg.methods)} methods, workers={workers or os.cpu_count()})\n")
        results[cond] = res
    if stress:
        _write_stress_summary(results, out_dir)
    return results


def _write_stress_summary(results: dict[str, dict], out_dir) -> None:
    rows = {c: {m: f"{s['successes']}/{s['n']}" for m, s in r["summary"].items()} for c, r in results.items()}
    lines = ["success rate per condition and method"]
    methods = list(next(iter(results.values()))["summary"])
    lines.append(f"{'condition':<24} " + " ".join(f"{m:>18}" for m in methods))
    for c, row in rows.items():
        lines.append(f"{c:<24} " + " ".join(f"{row[m]:>18}" for m in methods))
    text = "\n".join(lines)
    print(text)
    _atomic_write(Path(out_dir) / "stress_summary.txt", text + "\n")


def run_main(*, out_dir="results", seed=0, workers=None, progress=True) -> dict[str, Any]:
    """``handover-sim run``: make or reuse the demos, LOOCV, table, figures and a video in ``out_dir``."""
    t0 = time.perf_counter()
    out = Path(out_dir)
    demos_path = ensure_demos(out / "demos.npz", seed=seed, progress=progress)
    res = run_loocv_cli(out_dir=out, demos_path=demos_path, seed=seed, workers=workers, progress=progress)
    nominal = res["nominal"]
    from handover_sim.experiments import handover_figures

    paths = handover_figures.make_all(demos_path, nominal, out, seed=seed)
    for p in paths:
        print(f"wrote {p}")
    print(f"handover-sim run: {time.perf_counter() - t0:.0f} s in all")
    return nominal
