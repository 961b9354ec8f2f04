"""Fingerprints of whole closed-loop episodes, to check that a change keeps every output bit for bit.

    python scripts/episode_hashes.py OUT.json [--demos DEMOS.npz] [--folds 0,5,11]

Runs the LOOCV folds given (``run_fold``, one BLAS thread, as ``handover-sim loocv``) for the five
policies under seven configurations (task and joint representation; nominal, pause, 30 % occlusion,
1 cm sensor noise, speed change with the corrections, task with the corrections) and writes, per
episode, a SHA-256 of its record (the LOOCV's JSON row without the wall-time fields), of every array
of its ``EpisodeResult`` (times, wrist, joints, commands, gripper, grasp and cup positions; the
policy's wall times excluded) and of its plan history (time, phase samples and weights of each
plan). Run it before and after a change (``git stash``, or ``PYTHONPATH`` pointing at a copy of the
old package) and compare the two files with ``cmp``; ``--grid 0,1`` runs the first two
configurations only.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys

import numpy as np

GRID = (
    dict(representation="task"),
    dict(representation="joint"),
    dict(representation="task", condition="pause"),
    dict(representation="task", condition="occlusion_30pct"),
    dict(representation="task", condition="noise_1cm"),
    dict(representation="joint", condition="speed_change", terminal_correction=True),
    dict(representation="task", terminal_correction=True),
)
METHODS = ("online-paper", "online-continuous", "time-aligned", "fixed-phase", "online-tracker")
ARRAYS = ("t", "wrist_true", "wrist_obs", "q", "q_cmd", "gripper", "grasp_pos", "cup_grasp_pos")


def main(argv=None) -> None:
    import handover_sim
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig
    from handover_sim.experiments.handover.folds import run_fold

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("out")
    p.add_argument("--demos", default="data/demos.npz")
    p.add_argument("--folds", default="0,5,11")
    p.add_argument("--grid", default=None, help="indices of the configurations to run (default all)")
    a = p.parse_args(argv)
    print(f"package: {handover_sim.__file__}", file=sys.stderr)
    demos = DemoSet.load(a.demos)
    grid = GRID if a.grid is None else [GRID[int(i)] for i in a.grid.split(",")]
    out = {}
    for g in grid:
        cfg = LoocvConfig(methods=METHODS, **g)
        for fold in (int(f) for f in a.folds.split(",")):
            fr = run_fold(demos, fold, cfg, keep_artifacts=True)
            for rec in fr.records:
                rec = {k: v for k, v in rec.items() if "ms" not in k}  # wall times vary run to run
                art = fr.artifacts.episodes[rec["method"]]
                res = art.result
                h = hashlib.sha256(json.dumps(rec, sort_keys=True, default=str).encode())
                for name in ARRAYS:
                    h.update(np.ascontiguousarray(getattr(res, name)).tobytes())
                h.update(repr((res.outcome, res.detail, res.t_close, res.t_release, res.grasp_error,
                               res.max_velocity_ratio, res.limit_clips, res.warnings)).encode())
                for t, alphas, weights in art.history:
                    h.update(repr(t).encode())
                    h.update(alphas.tobytes())
                    h.update(weights.tobytes())
                out[f"{g}|fold {fold}|{rec['method']}"] = [h.hexdigest(), res.outcome]
        print(f"{g}: done", file=sys.stderr, flush=True)
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1, sort_keys=True)
    print(f"wrote {len(out)} episode fingerprints to {a.out}")


if __name__ == "__main__":
    main()
