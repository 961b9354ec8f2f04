"""The "online-tracker" policy's phase estimate against the person's true phase, fold by fold.

Runs LOOCV folds in the closed loop (the model learned on the other demos, the held-out motion
under the condition, physics) and prints per fold the outcome, the phase error (mean, RMS, max),
the share of control steps with the true phase inside the tracker's +-2 sd band, and the mean
error over the last part of the reach (true z >= 0.7). The same configuration as
``handover-sim loocv`` (task representation, corrections off unless asked, the calibrated observation
model unless ``--observation-model hand-set``); the same policy and episode seeds as its records.

    python scripts/track_phase_error.py --demos results/demos.npz --seed 0 \
        --folds 0 1 2 --conditions nominal pause
"""

from __future__ import annotations

import argparse

import numpy as np


def _value(current, text: str):
    """``text`` as a value of the type of ``current`` (bool from 0/1/true/false)."""
    if isinstance(current, bool):
        if text.lower() not in ("0", "1", "true", "false"):
            raise SystemExit(f"expected 0, 1, true or false, got {text!r}")
        return text.lower() in ("1", "true")
    return type(current)(text)


def run(demos, fold: int, cfg, settings=None, model_cache=None):
    """One closed-loop episode of the tracker; returns (result, track log (T, 5), true z (T,), policy).
    ``model_cache``: a dict kept per fold across conditions, so that a fold's model is fitted once
    (`fold_setup`; its conditions share the fit)."""
    from handover_sim.experiments.handover.config import sensor_noise
    from handover_sim.experiments.handover.folds import episode_seed, fold_policy, fold_setup
    from handover_sim.sim.episode import TaskConfig, run_episode
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    scene = HandoverScene()
    kin = ArmKinematics(scene)
    _, _, model, motion, occlusion = fold_setup(demos, fold, cfg, scene=scene, kinematics=kin, model_cache=model_cache)
    pol = fold_policy("online-tracker", model, motion, cfg, fold, joint_range=scene.joint_range, kinematics=kin)
    for key, value in (settings or {}).items():  # Tracking's settings, e.g. stop_rate=0.5
        if not hasattr(pol.phase, key):
            raise SystemExit(f"online-tracker has no setting {key!r}")
        setattr(pol.phase, key, _value(getattr(pol.phase, key), value))
    res = run_episode(scene, motion, pol, config=TaskConfig(obs_noise_std=sensor_noise(cfg), occlusion=occlusion),
                      rng=episode_seed(cfg, fold, "online-tracker"))
    log = pol.phase.track_log
    return res, log, motion.phase(log[:, 0]), pol


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--folds", type=int, nargs="+", default=None)
    p.add_argument("--conditions", nargs="+", default=["nominal"])
    p.add_argument("--representation", default="task")
    p.add_argument("--terminal-correction", action="store_true")
    p.add_argument("--observation-model", choices=["calibrated", "hand-set"], default="calibrated")
    p.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE",
                   help="settings of the tracker policy (Tracking's parameters), for trying values")
    a = p.parse_args()

    from threadpoolctl import threadpool_limits

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover.config import LoocvConfig

    demos = DemoSet.load(a.demos)
    folds = range(len(demos)) if a.folds is None else a.folds
    caches = {f: {} for f in folds}  # one per fold: fold_setup keeps one training set's models per dict
    for cond in a.conditions:
        cfg = LoocvConfig(seed=a.seed, condition=cond, methods=("online-tracker",),
                          representation=a.representation, terminal_correction=a.terminal_correction,
                          observation_model=a.observation_model)
        n_ok, all_err, all_cov = 0, [], []
        for f in folds:
            with threadpool_limits(limits=1):
                res, log, z_true, pol = run(demos, f, cfg, dict(kv.split("=", 1) for kv in a.set), caches[f])
            z, sd = log[:, 1], log[:, 2]
            err = z - z_true
            late = z_true >= 0.7
            cov = np.abs(err) <= 2 * sd
            all_err.append(err)
            all_cov.append(cov)
            n_ok += res.outcome == "success"
            print(f"{cond:>22s} fold {f:2d}: {res.outcome:<16s} err mean {err.mean():+.3f} RMS "
                  f"{np.sqrt(np.mean(err ** 2)):.3f} max {np.abs(err).max():.3f}  late mean "
                  f"{err[late].mean() if late.any() else np.nan:+.3f}  cover {cov.mean():.0%}  "
                  f"held {pol.phase.n_held_}  ms {np.median(res.policy_ms):.2f}"
                  + (f"  change at {pol.phase.change_at_:.2f} s" if getattr(pol.phase, "change_at_", None) is not None
                     else ""), flush=True)
        e, c = np.concatenate(all_err), np.concatenate(all_cov)
        print(f"{cond}: {n_ok}/{len(folds)} successes; phase error RMS {np.sqrt(np.mean(e ** 2)):.3f}, "
              f"max {np.abs(e).max():.3f}, coverage {c.mean():.0%}")


if __name__ == "__main__":
    main()
