"""The handover LOOCV with the calibrated interaction model against the hand-set one, and the
calibration's cost and choices per fold.

Two parts:

``compare``: read LOOCV results directories written by ``handover-sim loocv`` (``loocv.json``), or
``handover-sim sweep`` folders, in pairs (hand-set, calibrated; or any two observation models, e.g. the
calibrated one and ``--calibrate-refit search``, each column named by its run's config) and print, per
pair, over the folds both ran: successes, median grasp
error (episodes in which the gripper closed), joint RMS (mean +- sd), median alpha error at the
decision (50 cm of wrist motion), mean +-2 sigma coverage, per method::

    handover-sim loocv --demos runs/d0.npz --seed 0 --workers 1 --observation-model hand-set --out runs/cmp/task_hand_s0
    handover-sim loocv --demos runs/d0.npz --seed 0 --workers 1 --out runs/cmp/task_cal_s0
    python scripts/measure_handover_calib.py compare runs/cmp/task_hand_s0 runs/cmp/task_cal_s0 [more pairs]

and, per method, the paired difference of joint RMS (second minus first, mean +- standard error
over the folds where both have it).

``decompose``: the LOOCV of one demo set under fixed observation models that change one value at a
time from the hand-set one (the prior strength kappa, the wrist noise), beside the calibrated
model; each run's results go to ``OUT/<variant>/`` and the table (success, joint RMS, its paired
difference from the hand-set run, median alpha error, coverage, per method) is printed::

    python scripts/measure_handover_calib.py decompose --demos runs/d0.npz --seed 0 --out runs/decomp [--workers 2]

``cost``: fit the interaction model of some folds both ways (as the LOOCV does) and print the CPU
time of each, the calibration's share, its evaluations and the values it chose (wrist noise, kappa,
the never-observed DoFs whose noise needed nothing, the choices at a search range's edge, the
refit noises raised for a wide weight prior (``spread_raised``, `ProMP.fit`'s ``calibrate_spread``); with
``--repeat``, the least and the median CPU time of the repeated fits)::

    python scripts/measure_handover_calib.py cost --demos runs/d0.npz --folds 0 11 [--representation task] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import time
import warnings
from pathlib import Path

import numpy as np


def _records(path):
    """(config, records) of a ``handover-sim loocv`` results directory, or of a ``handover-sim sweep``
    folder (its finished nominal tasks; a record's fold is then (demo-set seed, fold))."""
    path = Path(path)
    if (path / "loocv.json").exists() or not (path / "tasks").is_dir():
        d = json.loads((path / "loocv.json").read_text())
        # the demo set by its file name: the config's seed is the LOOCV's, not the demo set's
        return dict(d["config"], demos=Path(d.get("demos", {}).get("path") or "?").name), d["folds"]
    recs, cfg, seeds = [], None, set()
    for f in sorted((path / "tasks").glob("seed*.json")):
        t = json.loads(f.read_text())
        if t.get("status") != "ok" or t["task"]["condition"] != "nominal":
            continue
        cfg = cfg or t["loocv_config"]
        seeds.add(t["task"]["seed"])
        recs += [dict(r, fold=(t["task"]["seed"], r["fold"])) for r in t["records"]]
    if cfg is None:
        raise SystemExit(f"{path}: no finished nominal sweep task")
    return dict(cfg, seed="s " + ",".join(str(x) for x in sorted(seeds)), demos="sweep"), recs


def _summary(recs):
    ok = [r for r in recs if r["success"]]
    ge = [r["grasp_error"] for r in recs if r.get("grasp_error") is not None]
    jr = np.array([r["joint_rms"] for r in recs if r.get("joint_rms") is not None], dtype=float)
    ae = [r["alpha_rel_error"] for r in recs if r.get("alpha_rel_error") is not None]
    cv = [r["coverage"] for r in recs if r.get("coverage") is not None]
    return {"success": f"{len(ok)}/{len(recs)}",
            "grasp_cm": f"{100 * np.median(ge):.2f}" if ge else "-",
            "joint_rms": f"{jr.mean():.3f} +- {jr.std():.3f}",
            "alpha_pct": f"{100 * np.median(ae):.1f}" if ae else "-",
            "coverage": f"{np.mean(cv):.2f}" if cv else "-"}


def _label(config):
    """The observation model a results directory was run with: "hand-set", "calibrated" or
    "calibrated, refit search" (``--calibrate-refit search``)."""
    om = config.get("observation_model", "hand-set")
    if om == "calibrated" and config.get("calibrate_refit", "calibrated") != "calibrated":
        return f"calibrated, refit {config['calibrate_refit']}"
    return om


def compare(dirs):
    if len(dirs) % 2:
        raise SystemExit("compare needs pairs of results directories (e.g. hand-set, calibrated)")
    header = False
    for a, b in zip(dirs[::2], dirs[1::2]):
        ca, ra = _records(a)
        cb, rb = _records(b)
        la, lb = _label(ca), _label(cb)
        if not header:
            print(f"| demo set | method | {la}: success / grasp med cm / joint RMS rad / alpha err % / coverage "
                  f"| {lb}: the same |")
            print("|---|---|---|---|")
            header = True
        folds = sorted({r["fold"] for r in ra} & {r["fold"] for r in rb})
        if folds and isinstance(folds[0], tuple):  # sweep folders: the demo sets both ran
            ca = dict(ca, seed="s " + ",".join(str(x) for x in sorted({f[0] for f in folds})))
        for m in ca["methods"]:
            s = [_summary([r for r in rr if r["method"] == m and r["fold"] in folds]) for rr in (ra, rb)]
            cells = [" / ".join(x[k] for k in ("success", "grasp_cm", "joint_rms", "alpha_pct", "coverage"))
                     for x in s]
            print(f"| {ca['demos']} seed {ca['seed']} {ca['representation']} ({len(folds)} folds) | {m} | {cells[0]} "
                  f"| {cells[1]} |")
        for m in ca["methods"]:
            d, se, n = _paired_rms(ra, rb, m, folds)
            if n:
                print(f"  {ca['demos']} seed {ca['seed']} {m}: joint RMS {lb} - {la} {d:+.4f} +- {se:.4f} rad "
                      f"({n} folds)")


def _paired_rms(ra, rb, method, folds):
    """Mean and standard error of the per-fold joint RMS difference b - a of ``method``."""
    a = {r["fold"]: r["joint_rms"] for r in ra if r["method"] == method and r.get("joint_rms") is not None}
    b = {r["fold"]: r["joint_rms"] for r in rb if r["method"] == method and r.get("joint_rms") is not None}
    both = [f for f in folds if f in a and f in b]
    if not both:
        return 0.0, 0.0, 0
    d = np.array([b[f] - a[f] for f in both])
    se = float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
    return float(d.mean()), se, d.size


#: (name, observation model, wrist noise m, kappa): one value changed at a time from the hand-set
DECOMPOSITION = (("hand-set", "hand-set", 0.003, 1e-3), ("kappa 1e-6", "hand-set", 0.003, 1e-6),
                 ("kappa 1e-2", "hand-set", 0.003, 1e-2), ("wrist 3.6 mm, kappa 1e-6", "hand-set", 0.0036, 1e-6),
                 ("wrist 2 mm, kappa 1e-6", "hand-set", 0.002, 1e-6), ("wrist 1 mm, kappa 1e-6", "hand-set", 0.001, 1e-6),
                 ("calibrated", "calibrated", 0.003, 1e-3))


def decompose(demos_path, seed, out, workers, methods):
    from handover_sim.experiments.handover import LoocvConfig, run_loocv, write_results

    runs = {}
    for name, om, wrist, kappa in DECOMPOSITION:
        cfg = LoocvConfig(seed=seed, representation="task", methods=tuple(methods), observation_model=om,
                          model_wrist_noise=wrist, model_cov_prior=kappa)
        res = run_loocv(demos_path, cfg, workers=workers, progress=False)
        write_results(res, Path(out) / name.replace(" ", "_").replace(",", ""))
        runs[name] = res["folds"]
    base = runs["hand-set"]
    folds = sorted({r["fold"] for r in base})
    print("| variant | method | success / grasp med cm / joint RMS rad / alpha err % / coverage | joint RMS - hand-set |")
    print("|---|---|---|---|")
    for name, recs in runs.items():
        for m in methods:
            x = _summary([r for r in recs if r["method"] == m])
            d, se, n = _paired_rms(base, recs, m, folds)
            cell = " / ".join(x[k] for k in ("success", "grasp_cm", "joint_rms", "alpha_pct", "coverage"))
            print(f"| {name} | {m} | {cell} | {d:+.4f} +- {se:.4f} |")


def cost(demos_path, folds, representation, repeat=1, seed=0):
    from threadpoolctl import threadpool_limits

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_setup
    from handover_sim.experiments.handover.folds import model_record
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    import scipy.linalg  # noqa: F401  (scipy's OpenBLAS loaded before the thread limit, as run_fold)

    from handover_sim.promp._threads import set_threads

    ds = DemoSet.load(demos_path)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    ratios = []
    set_threads(1)  # the CPU of the plain loop, as a LOOCV worker fits (the core's threads add CPU for wall time)
    with threadpool_limits(limits=1):
        for fold in folds:
            out = {"fold": fold}
            cpu, models = {}, {}
            for _ in range(max(1, repeat)):  # the least of repeated timings (alternating): the machine is shared
                for om in ("hand-set", "calibrated"):
                    cfg = LoocvConfig(seed=seed, representation=representation, observation_model=om)
                    t0 = time.process_time()
                    with warnings.catch_warnings(record=True):
                        warnings.simplefilter("always")
                        _, _, model, _, _ = fold_setup(ds, fold, cfg, scene=scene, kinematics=kin)
                    cpu.setdefault(om, []).append(time.process_time() - t0)
                    models[om] = model
            for om in ("hand-set", "calibrated"):
                model = models[om]
                p = model.promp
                rec = {"cpu_s": round(min(cpu[om]), 2), "cpu_s_median": round(float(np.median(cpu[om])), 2),
                       "threshold": round(model.evidence_threshold, 2)}
                # the observation model as loocv.json's "models" records it, and what only this report shows
                rec.update({k: v for k, v in model_record(model, fold).items() if k != "fold"})
                if p.calibration_:
                    c = p.calibration_
                    rec.update(calibration_s=round(c["seconds"], 2), evaluations=c["n_evals"],
                               wrist_noise_chosen_mm=np.round(  # before the sensor's floor
                                   1000 * np.sqrt(np.asarray(c["noise_var"][:3])), 2).tolist(),
                               robot_noise_none=c.get("noise_at_floor"), spread_raised_rows=c.get("spread_raised"))
                out[om] = rec
            ratios.append(out["calibrated"]["cpu_s"] / out["hand-set"]["cpu_s"])
            print(json.dumps(out), flush=True)
    print(f"CPU time of the calibrated fit over the hand-set fit: {min(ratios):.1f}-{max(ratios):.1f}x "
          f"over {len(ratios)} folds (the calibration wall time is timed on the calibration alone)")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    c = sub.add_parser("compare")
    c.add_argument("dirs", nargs="+")
    dc = sub.add_parser("decompose")
    dc.add_argument("--demos", required=True)
    dc.add_argument("--seed", type=int, default=0)
    dc.add_argument("--out", required=True)
    dc.add_argument("--workers", type=int, default=2)
    dc.add_argument("--methods", nargs="+", default=["online-paper", "online-continuous"])
    k = sub.add_parser("cost")
    k.add_argument("--demos", required=True)
    k.add_argument("--folds", type=int, nargs="+", default=[0])
    k.add_argument("--representation", default="task")
    k.add_argument("--seed", type=int, default=0, help="the LOOCV seed (its recording noise and model seeds)")
    k.add_argument("--repeat", type=int, default=1,
                   help="fit each model this many times and report the least and the median CPU time")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        compare(a.dirs)
    elif a.cmd == "decompose":
        decompose(a.demos, a.seed, a.out, a.workers, a.methods)
    else:
        cost(a.demos, a.folds, a.representation, a.repeat, a.seed)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
