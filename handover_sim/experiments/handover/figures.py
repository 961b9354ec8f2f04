"""Figures and video of the handover LOOCV from kept fold artifacts: Fig. 7 analog, phase posterior, mp4.

The figures read :class:`~handover_sim.experiments.handover.folds.FoldArtifacts` (kept by the LOOCV
for the folds shown), so they do not run those folds again; only the video re-runs one episode, to
render it.

- :func:`plot_fig7`: for one fold, the wrist x, y, z and four robot joints over time: the training
  demonstrations (grey), the observed part of the test movement, the prediction mean +- 2 sigma at
  the decision (50 cm observed) and the ground truth; time-aligned oracle (left) vs online phase
  estimation (right), as in the paper's Fig. 7(a) and 7(b).
- :func:`plot_phase_posterior`: the continuous-mode posterior p(alpha | D) over time, with its
  mean +- std and the true alpha.
- :func:`render_fold_video`: an mp4 of one fold's closed-loop episode from the overview camera, the
  observed wrist path and the predicted grasp-site path drawn in the scene.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from handover_sim.experiments.handover.config import LoocvConfig
from handover_sim.experiments.handover.folds import FoldArtifacts, episode_seed, fold_policy
from handover_sim.experiments.plots import save_figure  # also selects the Agg backend

__all__ = ["plot_fig7", "plot_phase_posterior", "render_fold_video", "make_all", "choose_folds"]

JOINTS_SHOWN = (0, 1, 3, 5)  # q1, q2, q4, q6
PATH_SPACING = 0.02  # m between the points of the video's path tubes


def _plt():
    import matplotlib.pyplot as plt  # plots.py selects the Agg backend

    return plt


def choose_folds(demos) -> dict[str, int]:
    """The fastest, the slowest and the median-duration demonstration's fold indices."""
    d = np.array([x.duration for x in demos])
    order = np.argsort(d, kind="stable")
    return {"fastest": int(order[0]), "median": int(order[len(order) // 2]), "slowest": int(order[-1])}


def plot_fig7(art: FoldArtifacts, path: Path, *, methods=("time-aligned", "online-paper")) -> Path:
    """The paper's Fig. 7 for one fold."""
    plt = _plt()
    from matplotlib.collections import LineCollection
    test = art.test_demo
    truth = test.trajectory()
    train = art.train_trajectories
    dims = [0, 1, 2] + [3 + j for j in JOINTS_SHOWN]
    labels = ["wrist x (m)", "wrist y (m)", "wrist z (m)"] + [f"q{j + 1} (rad)" for j in JOINTS_SHOWN]
    fig, axes = plt.subplots(len(dims), len(methods), figsize=(5.2 * len(methods), 1.7 * len(dims)),
                             sharex=True, squeeze=False)
    for c, m in enumerate(methods):
        dec = art.episodes[m].decision
        res = art.episodes[m].result
        title = {"time-aligned": "(a) time-aligned (oracle: true phase)",
                 "online-paper": "(b) online phase estimation (paper mode)",
                 "online-continuous": "online phase estimation (continuous)",
                 "fixed-phase": "fixed mean phase"}.get(m, m)
        axes[0, c].set_title(title, fontsize=9)
        for r, d in enumerate(dims):
            ax = axes[r, c]
            # the training demos as one artist per axes (drawn as 21 lines were, at a fraction of the cost)
            ax.add_collection(LineCollection([np.column_stack([np.arange(x.shape[0]) * test.dt, x[:, d]])
                                              for x in train], colors="0.8", linewidths=0.6))
            ax.plot(test.t, truth[:, d], "k--", lw=1.2, label="ground truth")
            if dec is not None:
                pred = dec["prediction"]
                mu, sd = pred.mean[:, d], np.sqrt(pred.var[:, d])
                ax.fill_between(pred.t, mu - 2 * sd, mu + 2 * sd, color="tab:red", alpha=0.25, lw=0)
                ax.plot(pred.t, mu, color="tab:red", lw=1.2, label="prediction (mean +- 2 sd)")
                k = dec["step"] + 1
                if d < 3:
                    ax.plot(res.t[:k], res.wrist_obs[:k, d], color="tab:blue", lw=1.5, label="observed")
                ax.axvline(dec["t"], color="tab:blue", lw=0.8, ls=":")
            ax.set_ylabel(labels[r], fontsize=8)
            ax.tick_params(labelsize=7)
        axes[-1, c].set_xlabel("time (s)", fontsize=8)
    axes[0, -1].legend(fontsize=6, loc="best")
    fig.suptitle(f"fold {art.fold}: demo duration {test.duration:.2f} s", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)  # atomic write, closes the figure


def posterior_snapshot(history, t: float) -> tuple[np.ndarray, np.ndarray]:
    """The phase samples (sorted) and their weights of the policy update nearest time ``t`` (s).

    ``history`` holds ``(t, phase_samples (S,), weights (S,))`` per update. The sample set changes
    whenever the continuous policy resamples its phases, so every update is read with its own
    samples.
    """
    times = np.array([h[0] for h in history])
    k = int(np.argmin(np.abs(times - t)))
    a, w = np.asarray(history[k][1]), np.asarray(history[k][2])
    order = np.argsort(a)
    return a[order], w[order]


def plot_phase_posterior(art: FoldArtifacts, path: Path, *, method: str = "online-continuous") -> Path:
    """p(alpha | D) over time for the continuous online policy of one fold."""
    plt = _plt()
    hist = art.episodes[method].history
    test = art.test_demo
    alpha_true = 1.0 / test.duration
    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(10, 3.6))
    if hist:
        t = np.array([h[0] for h in hist])
        mean = np.array([np.sum(h[1] * h[2]) for h in hist])
        sd = np.sqrt(np.maximum(0, np.array([np.sum(h[1] ** 2 * h[2]) for h in hist]) - mean ** 2))
        ax0.plot(t, mean, color="tab:red", label="posterior mean")
        ax0.fill_between(t, mean - sd, mean + sd, color="tab:red", alpha=0.25, lw=0, label="+- 1 sd")
        ax0.axhline(alpha_true, color="k", ls="--", label="true alpha")
        ax0.set_xlabel("time (s)")
        ax0.set_ylabel("alpha (1/s)")
        ax0.legend(fontsize=7)
        for frac, shade in zip((0.1, 0.2, 0.4, 0.6, 0.8), (0.8, 0.6, 0.45, 0.3, 0.0)):
            a, w = posterior_snapshot(hist, frac * test.duration)
            ax1.plot(a, w, color=str(shade), marker=".", lw=1, label=f"{int(frac * 100)}% of the movement")
        ax1.axvline(alpha_true, color="tab:red", lw=1.5)
        ax1.set_xlabel("alpha sample (1/s)")
        ax1.set_ylabel("weight of sample alpha_j given D")
        ax1.legend(fontsize=7)
    fig.suptitle(f"phase posterior, fold {art.fold} ({method}), {len(hist)} updates", fontsize=10)
    fig.tight_layout()
    return save_figure(fig, path)  # atomic write, closes the figure


def render_fold_video(art: FoldArtifacts, path: Path, *, config: LoocvConfig | None = None,
                      method: str = "online-continuous", width: int = 640, height: int = 480,
                      camera: str = "overview", every: int = 4) -> Path:
    """Run one fold's episode of ``method`` again (nominal condition), rendering it, and write an
    mp4 with the observed wrist path and the predicted grasp-site path drawn."""
    import mujoco

    from handover_sim.policy import POSE_POS_DIMS, ROBOT_DIMS
    from handover_sim.sim.episode import TaskConfig, run_episode
    from handover_sim.sim.render import Overlay, Renderer, VideoWriter, thin_path
    from handover_sim.sim.scene import HandoverScene

    config = config or LoocvConfig()
    fold, model, motion = art.fold, art.model, art.motion
    scene = HandoverScene()
    policy = fold_policy(method, model, motion, config, fold, joint_range=scene.joint_range)
    fk = mujoco.MjData(scene.model)
    grasp_site = scene.site_id("grasp")
    observed: list[np.ndarray] = []
    cache: dict = {"plan": None, "path": None}

    def predicted_path() -> np.ndarray | None:
        plan = policy.plan_
        if plan is None:
            return None
        # the plan object itself is held and compared, not its id(): a new plan can reuse the id
        # of a freed one, and the drawn path would then be a stale plan's
        if cache["plan"] is not plan:
            cache["plan"] = plan
            full = policy.full_plan()  # continuous re-plans compute only the rows they use
            if model.representation == "task":  # the predicted grasp-site path itself
                cache["path"] = thin_path(full.mean[:, list(POSE_POS_DIMS)], PATH_SPACING)
            else:
                pts = []
                for q in full.mean[::5][:, list(ROBOT_DIMS)]:
                    fk.qpos[:] = scene.data.qpos
                    fk.qpos[scene.arm_qpos_adr] = q
                    mujoco.mj_kinematics(scene.model, fk)
                    pts.append(fk.site_xpos[grasp_site].copy())
                cache["path"] = thin_path(np.array(pts), PATH_SPACING)
        return cache["path"]

    with Renderer(scene, width=width, height=height) as r, VideoWriter(path, fps=1.0 / (scene.control_dt * every)) as vw:
        def on_step(sc, obs):
            observed.append(obs.wrist)
            if obs.step % every:
                return
            # both paths as tubes through points 2 cm apart (`thin_path`): they look as the sphere
            # per row did, with a fraction of the geoms (each costs render time)
            overlays = [Overlay(thin_path(np.array(observed), PATH_SPACING), rgba=(0.1, 0.4, 1.0, 0.9), radius=0.008,
                                path=True)]
            p = predicted_path()
            if p is not None:
                overlays.append(Overlay(p, rgba=(1.0, 0.2, 0.1, 0.8), radius=0.008, path=True))
            vw.write(r.render(camera=camera, overlays=overlays))

        res = run_episode(scene, motion, policy, config=TaskConfig(obs_noise_std=config.obs_noise_std),
                          rng=episode_seed(config, fold, method), on_step=on_step)
    print(f"video fold {fold} ({method}): {res.outcome} {res.detail}")
    return Path(path)


def make_all(nominal_result: dict, out_dir, *, shown: dict[str, int], video: bool = True) -> list[Path]:
    """Fig. 7 analogs for the folds ``shown`` (label -> fold; their artifacts must be in
    ``nominal_result["artifacts"]``), the median fold's phase posterior and its video."""
    out = Path(out_dir)
    cfg = LoocvConfig.from_dict(nominal_result["config"])
    arts = nominal_result["artifacts"]
    paths = []
    for label, fold in shown.items():
        paths.append(plot_fig7(arts[fold], out / f"fig7_fold{fold:02d}_{label}.png"))
        if label == "median":
            paths.append(plot_phase_posterior(arts[fold], out / f"phase_posterior_fold{fold:02d}.png"))
    if video and "median" in shown:
        fold = shown["median"]
        paths.append(render_fold_video(arts[fold], out / f"handover_fold{fold:02d}.mp4", config=cfg))
    return paths
