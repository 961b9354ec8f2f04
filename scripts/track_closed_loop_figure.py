"""The phase estimate of the "online-tracker" policy over time in the closed loop, under a pause.

Runs one LOOCV fold (the model learned on the other demos, the held-out motion under the
condition, physics in the loop; the task representation without corrections unless asked) and
plots the true phase of the human, the policy's phase estimate +- 2 sd (with the default
``phase_source="clock"`` the continuous mode's posterior on the movement clock), the phase the
robot's plan follows, and the particle tracker's p(stopped).

    python scripts/track_closed_loop_figure.py --demos results/demos.npz --fold 1 \
        --condition pause --out results/track_closed_loop_fold01.png
"""

from __future__ import annotations

import argparse

import numpy as np


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", required=True)
    p.add_argument("--fold", type=int, default=0)
    p.add_argument("--condition", default="pause")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="track_closed_loop.png")
    p.add_argument("--representation", default="task")
    p.add_argument("--terminal-correction", action="store_true")
    a = p.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handover_sim._io import atomic_path
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover.config import LoocvConfig, sensor_noise
    from handover_sim.experiments.handover.folds import episode_seed, fold_policy, fold_setup
    from handover_sim.sim.episode import TaskConfig, run_episode
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    demos = DemoSet.load(a.demos)
    cfg = LoocvConfig(seed=a.seed, condition=a.condition, methods=("online-tracker",),
                      representation=a.representation, terminal_correction=a.terminal_correction)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    _, _, model, motion, occlusion = fold_setup(demos, a.fold, cfg, scene=scene, kinematics=kin)
    pol = fold_policy("online-tracker", model, motion, cfg, a.fold, joint_range=scene.joint_range, kinematics=kin)
    plan_z: dict[int, float] = {}
    update = pol.phase.update

    def logged(obs, wrist):  # the phase of each plan the policy accepts
        u = update(obs, wrist)
        if u.prediction is not None:
            plan_z[obs.step] = float(u.prediction.z_mean[min(obs.step, u.prediction.z_mean.shape[0] - 1)])
        return u

    pol.phase.update = logged
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):  # as the LOOCV runs a fold
        res = run_episode(scene, motion, pol, config=TaskConfig(obs_noise_std=sensor_noise(cfg), occlusion=occlusion),
                          rng=episode_seed(cfg, a.fold, "online-tracker"))
    log = pol.phase.track_log
    t, z, sd, p_stop = log[:, 0], log[:, 1], log[:, 2], log[:, 3]
    z_true = motion.phase(t)
    err = z - z_true
    print(f"fold {a.fold} ({a.condition}): outcome {res.outcome} {res.detail}; human arrives {motion.t_end:.2f} s, "
          f"gripper closed at {res.t_close} s")
    print(f"phase error over {t.size} steps: mean {err.mean():+.3f}, RMS {np.sqrt(np.mean(err ** 2)):.3f}, "
          f"max |err| {np.abs(err).max():.3f}; true z within +-2 sd at {np.mean(np.abs(err) <= 2 * sd):.0%} of steps")
    print(f"policy ms per step: median {np.median(res.policy_ms):.2f} "
          f"(steps with the tracker running: {np.median(res.policy_ms[:t.size]):.2f})")

    fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    ax.plot(t, z_true, "k-", lw=1.5, label="true phase")
    ax.plot(t, z, "C0-", lw=1.2, label="estimate (movement clock)" if pol.phase.phase_source == "clock"
            else "tracker estimate")
    ax.fill_between(t, z - 2 * sd, z + 2 * sd, color="C0", alpha=0.25, lw=0, label="$\\pm$2 sd")
    ks = np.array(sorted(plan_z))
    if ks.size:
        ax.plot(ks * model.dt, [plan_z[k] for k in ks], "C1.", ms=2, label="robot's plan phase")
    ax.set_ylabel("phase z")
    ax.set_ylim(-0.05, 1.08)
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title(f"fold {a.fold}, {a.condition}: {res.outcome}", fontsize=10)
    ax2.plot(t, p_stop, "C3-", lw=1.0)
    ax2.set_ylabel("p(stopped)")
    ax2.set_xlabel("t (s)")
    ax2.set_ylim(-0.05, 1.05)
    fig.tight_layout()
    with atomic_path(a.out) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
