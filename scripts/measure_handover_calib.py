"""The handover LOOCV with the calibrated interaction model against the hand-set one, and the
calibration's cost and choices per fold.

Two parts:

``compare``: read LOOCV results directories written by ``handover-sim loocv`` (``loocv.json``) in
pairs (hand-set, calibrated) and print, per pair, over the folds both ran: successes, median grasp
error (episodes in which the gripper closed), joint RMS (mean +- sd), median alpha error at the
decision (50 cm of wrist motion), mean +-2 sigma coverage, per method::

    handover-sim loocv --demos runs/d0.npz --seed 0 --workers 1 --observation-model hand-set --out runs/cmp/task_hand_s0
    handover-sim loocv --demos runs/d0.npz --seed 0 --workers 1 --out runs/cmp/task_cal_s0
    python scripts/measure_handover_calib.py compare runs/cmp/task_hand_s0 runs/cmp/task_cal_s0 [more pairs]

``cost``: fit the interaction model of some folds both ways (as the LOOCV does) and print the CPU
time of each, the calibration's share, its evaluations and the values it chose (wrist noise, kappa,
the never-observed DoFs whose noise needed nothing, the choices at a search range's edge)::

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
    d = json.loads((Path(path) / "loocv.json").read_text())
    return d["config"], d["folds"]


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


def compare(dirs):
    if len(dirs) % 2:
        raise SystemExit("compare needs pairs of results directories (hand-set, calibrated)")
    print("| demo set | method | hand-set: success / grasp med cm / joint RMS rad / alpha err % / coverage "
          "| calibrated: the same |")
    print("|---|---|---|---|")
    for a, b in zip(dirs[::2], dirs[1::2]):
        ca, ra = _records(a)
        cb, rb = _records(b)
        folds = sorted({r["fold"] for r in ra} & {r["fold"] for r in rb})
        for m in ca["methods"]:
            s = [_summary([r for r in rr if r["method"] == m and r["fold"] in folds]) for rr in (ra, rb)]
            cells = [" / ".join(x[k] for k in ("success", "grasp_cm", "joint_rms", "alpha_pct", "coverage"))
                     for x in s]
            print(f"| seed {ca['seed']} {ca['representation']} ({len(folds)} folds) | {m} | {cells[0]} | {cells[1]} |")


def cost(demos_path, folds, representation, repeat=1):
    from threadpoolctl import threadpool_limits

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_setup
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    import scipy.linalg  # noqa: F401  (scipy's OpenBLAS loaded before the thread limit, as run_fold)

    ds = DemoSet.load(demos_path)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    ratios = []
    with threadpool_limits(limits=1):
        for fold in folds:
            out = {"fold": fold}
            cpu, models = {}, {}
            for _ in range(max(1, repeat)):  # the least of repeated timings (alternating): the machine is shared
                for om in ("hand-set", "calibrated"):
                    cfg = LoocvConfig(seed=0, representation=representation, observation_model=om)
                    t0 = time.process_time()
                    with warnings.catch_warnings(record=True):
                        warnings.simplefilter("always")
                        _, _, model, _, _ = fold_setup(ds, fold, cfg, scene=scene, kinematics=kin)
                    cpu[om] = min(cpu.get(om, float("inf")), time.process_time() - t0)
                    models[om] = model
            for om in ("hand-set", "calibrated"):
                model = models[om]
                p = model.promp
                rec = {"cpu_s": round(cpu[om], 2), "threshold": round(model.evidence_threshold, 2)}
                if p.calibration_:
                    c = p.calibration_
                    rec.update(calibration_s=round(c["seconds"], 2), evaluations=c["n_evals"],
                               kappa=p.prior_strength_,
                               wrist_noise_mm=np.round(1000 * np.sqrt(p.predict_noise_var_[:3]), 2).tolist(),
                               robot_noise_none=c.get("noise_at_floor"), edge=c["edge"])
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
    k = sub.add_parser("cost")
    k.add_argument("--demos", required=True)
    k.add_argument("--folds", type=int, nargs="+", default=[0])
    k.add_argument("--representation", default="task")
    k.add_argument("--repeat", type=int, default=1, help="fit each model this many times and report the least CPU time")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        compare(a.dirs)
    else:
        cost(a.demos, a.folds, a.representation, a.repeat)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
