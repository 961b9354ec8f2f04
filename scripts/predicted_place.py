"""Predicted handover place over time, per representation: how the prediction converges on the cup.

For every leave-one-out fold the interaction model (joint and task representation) is learned from
the other demos, and the held-out wrist (with 1 mm motion-capture noise, as in the LOOCV) is
observed row by row. Every ``--every`` rows the phase posterior and the prediction are computed from
all rows so far (15 phase samples refined by 4 rounds, as the policies), and the predicted place of
the grasp at the handover is compared with the cup's true grasp point:

- joint representation: forward kinematics of the predicted joints at the end of the movement
  (where the robot's plan puts the gripper), and the predicted wrist end plus the learned
  wrist-to-cup offset (where the model thinks the person will stop);
- task representation: the predicted grasp-site position at the end (where the plan puts it).

Writes ``predicted_place.json`` (per fold and time) and ``predicted_place.png`` (median and quartiles
over the folds against the fraction of the movement observed).

    python scripts/predicted_place.py --demos data/demos.npz --out results/predicted_place

The wrist noise and phase samples use their own seed streams (97, 96) of
:func:`handover_sim.experiments.handover.fold_seed`, apart from the LOOCV's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    from handover_sim._io import atomic_path
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_seed, fold_setup
    from handover_sim.policy import POSE_POS_DIMS, WRIST_DIMS
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos", required=True)
    ap.add_argument("--out", default="results/predicted_place")
    ap.add_argument("--every", type=int, default=10, help="rows between predictions")
    ap.add_argument("--folds", type=int, nargs="*", default=None)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)

    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS before the thread limit, as run_fold)

    ds = DemoSet.load(a.demos)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    folds = range(len(ds)) if a.folds is None else a.folds
    fracs = np.linspace(0.1, 1.0, 19)
    rows = []
    with threadpool_limits(limits=1):
        for fold in folds:
            rec = {"fold": fold}
            for rep in ("joint", "task"):
                cfg = LoocvConfig(seed=a.seed, representation=rep)
                _, test, model, motion, _ = fold_setup(ds, fold, cfg, scene=scene, kinematics=kin)
                rng = np.random.default_rng(fold_seed(a.seed, fold, 97))
                wrist = test.wrist + cfg.obs_noise_std * rng.standard_normal(test.wrist.shape)
                T = wrist.shape[0]
                cup = test.cup_place
                e_plan, e_wrist = [], []
                for f in fracs:
                    m = max(2, int(round(f * T)))
                    pred = model.sampler.predict(wrist[:m], test.dt, dims=list(WRIST_DIMS), n_samples=15,
                                                 rng=fold_seed(a.seed, fold, 96), refine=4, return_var=False)
                    end = pred.mean[-1]
                    e_wrist.append(float(np.linalg.norm(end[:3] + model.cup_offset - cup)))
                    if rep == "task":
                        e_plan.append(float(np.linalg.norm(end[list(POSE_POS_DIMS)] - cup)))
                    else:
                        e_plan.append(float(np.linalg.norm(kin.pose(end[3:10])[0] - cup)))
                rec[rep] = {"plan_error": e_plan, "wrist_error": e_wrist}
            rows.append(rec)
            print(f"fold {fold}: at the end joint {rec['joint']['plan_error'][-1] * 100:.2f} cm, "
                  f"task {rec['task']['plan_error'][-1] * 100:.2f} cm, "
                  f"wrist {rec['task']['wrist_error'][-1] * 100:.2f} cm", flush=True)

    print_table(rows, fracs)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "predicted_place.json") as tmp:
        tmp.write_text(json.dumps({"demos": str(a.demos), "fractions": fracs.tolist(), "folds": rows}, indent=1))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    series = [("joint", "plan_error", "joint: FK of the predicted joints"),
              ("task", "plan_error", "task: predicted grasp position"),
              ("task", "wrist_error", "predicted wrist end + offset")]
    for rep, key, label in series:
        e = 100 * np.array([r[rep][key] for r in rows])
        med = np.median(e, axis=0)
        line, = ax.plot(fracs, med, label=label)
        ax.fill_between(fracs, np.percentile(e, 25, axis=0), np.percentile(e, 75, axis=0),
                        color=line.get_color(), alpha=0.2)
    ax.axvline(float(np.median([np.argmax(np.linalg.norm(d.wrist - d.wrist[0], axis=1) >= 0.5) / d.n_steps
                                for d in ds])), color="0.5", ls=":", label="50 cm (median)")
    ax.axhline(0.8, color="0.3", ls="--", lw=0.8, label="0.8 cm (issue 12's target)")
    ax.set_yscale("log")
    ax.set_xlabel("fraction of the movement observed")
    ax.set_ylabel("predicted handover place - cup (cm)")
    ax.set_title(f"leave-one-out, {len(rows)} folds: median and quartiles")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "predicted_place.png", dpi=120)
    print(f"wrote {out / 'predicted_place.png'}")
    return 0


TABLE_FRACTIONS = (0.4, 0.5, 0.6, 0.8, 1.0)


def print_table(rows, fracs) -> None:
    """The README's table: median over the folds of the predicted place's distance to the cup (cm)
    at the shares of the movement observed in TABLE_FRACTIONS."""
    cols = [int(np.argmin(np.abs(fracs - f))) for f in TABLE_FRACTIONS]
    print(f"median over {len(rows)} folds, cm | " + " | ".join(f"{100 * f:.0f} %" for f in TABLE_FRACTIONS))
    for rep, label in (("task", "task: predicted grasp position to cup"),
                       ("joint", "joint: forward kinematics of the predicted joints to cup")):
        e = 100 * np.array([r[rep]["plan_error"] for r in rows])
        print(f"{label} | " + " | ".join(f"{np.median(e[:, c]):.2f}" for c in cols))


if __name__ == "__main__":
    raise SystemExit(main())
