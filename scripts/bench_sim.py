"""Speed of the handover scene: physics real-time factor and render frames per second.

    python scripts/bench_sim.py [--repeats 5] [--physics] [--episodes DEMOS.npz] [--folds 0,7,14]
                                [--representation joint|task]
    python scripts/bench_sim.py --figures DEMOS.npz [--repeats 3]

With ``--episodes DEMOS.npz`` (a DemoSet, e.g. run/demos.npz of ``handover-sim run``) it prints the
episode loop's real-time factor (simulated seconds per wall second, one core: one BLAS thread, as
the LOOCV runs) of whole closed-loop episodes of the nominal LOOCV folds given, policy included,
for the continuous and the paper-mode policy and for a policy that only holds the home posture
(the runner and physics alone), beside bare ``mj_step`` on the same scene over the same simulated
time; and the policy's share of the wall time. Each real-time factor is printed also per CPU second
of the process (``time.process_time``), which a shared machine's load disturbs much less.

With ``--figures DEMOS.npz`` it prints only the CPU time of what ``handover-sim run`` makes in its
own process after the LOOCV (the Fig. 7 analogs, the phase-posterior figure, the video), on the
artifacts of the folds it shows, run first.

With ``--physics`` it also prints the physics figures of issue 3: flange drift at home over 5 s,
0.2 rad joint-step tracking errors after 1 s, grasp slip at three handover places, and the
warnings of 10 s under random bounded control.

Prints medians over repeats of (a) the full scene stepped under a servo hold with the cup welded
to the hand (physics only; real-time factor = simulated seconds per wall second), (b) the same
while holding the cup in the closed gripper, and (c) offscreen frames per second at 640x480 from
the overview camera (update_scene + render + read-back; default Renderer: no shadows, no MSAA), and
(d) the CPU per frame with the video's overlays, a 600-row path as spheres and as a tube. Figures
only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def _physics_rtf(scene, seconds: float) -> float:
    n = int(round(seconds / scene.model.opt.timestep))
    t0 = time.perf_counter()
    scene.step(n)
    wall = time.perf_counter() - t0
    return seconds / wall


def physics_figures() -> None:
    """Print drift, tracking, grasp slip and warnings (the scenarios of tests/test_scene.py)."""
    from handover_sim.sim.ik import solve_site_ik
    from handover_sim.sim.scene import (CUP_OFFSET_IN_WRIST, GRASP_SEED_Q, HANDOVER_BOX, HOME_Q,
                                        WRIST_START, HandoverScene)

    s = HandoverScene()
    p0 = s.site_pos("flange")
    s.step_control()
    for _ in range(499):
        s.step_control()
    print(f"home drift at the flange after 5 s: {np.linalg.norm(s.site_pos('flange') - p0) * 1e3:.4f} mm")
    errs, peaks = [], []
    for j in range(7):
        s.reset()
        q_t = HOME_Q.copy()
        q_t[j] += 0.2
        s.set_arm_target(q_t)
        pk = 0.0
        for _ in range(100):
            s.step_control()
            pk = max(pk, abs(s.arm_torque()[j]))
        errs.append(abs(s.arm_qpos()[j] - q_t[j]))
        peaks.append(pk / s.torque_limits[j])
    print("0.2 rad step, |error| after 1 s (rad): " + " ".join(f"{e:.2e}" for e in errs))
    print("  peak torque / limit:                 " + " ".join(f"{p:.2f}" for p in peaks))

    def drive(qa, qb, n):
        for k in range(n):
            a = (k + 1) / n
            a = a * a * (3 - 2 * a)
            s.set_arm_target(qa + a * (qb - qa))
            s.step_control()

    for place in (HANDOVER_BOX.mean(axis=1), np.array([0.67, 0.13, 1.02]), np.array([0.93, -0.13, 1.18])):
        s.reset()
        s.set_wrist(place - CUP_OFFSET_IN_WRIST.pos)
        s.place_cup_in_hand()
        R, p = s.site_xmat("cup_grasp"), s.site_pos("cup_grasp")
        up = 1.0 if p[2] >= 1.11 else -1.0
        q_pre = solve_site_ik(s, p - 0.06 * R[:, 2] + [0, 0, 0.1 * up], R, GRASP_SEED_Q).q
        q_g = solve_site_ik(s, p, R, q_pre).q
        q_up = solve_site_ik(s, p + [0, 0, 0.2], R, q_g).q
        drive(HOME_Q, q_pre, 150)
        drive(q_pre, q_g, 100)
        for _ in range(30):
            s.step_control()
        track = np.linalg.norm(s.site_pos("grasp") - p)
        s.set_gripper(1.0)
        for _ in range(50):
            s.step_control()
        s.release_cup()
        rel = lambda: s.site_xmat("grasp").T @ (s.site_pos("cup") - s.site_pos("grasp"))  # noqa: E731
        r0, slip = rel(), 0.0
        for k in range(200):
            a = min(1.0, (k + 1) / 100)
            a = a * a * (3 - 2 * a)
            s.set_arm_target(q_g + a * (q_up - q_g))
            s.step_control()
            slip = max(slip, float(np.linalg.norm(rel() - r0)))
        print(f"grasp at {np.round(place, 2)}: grasp-site error before closing {track * 1e3:.2f} mm, jaw opening "
              f"{s.gripper_opening() * 1e3:.1f} mm, max slip over 2 s (arm 20 cm up) {slip * 1e3:.2f} mm, "
              f"final slip {np.linalg.norm(rel() - r0) * 1e3:.2f} mm, in gripper {s.cup_in_gripper()}, "
              f"warnings {s.warnings() or 'none'}")
    s.reset()
    rng = np.random.default_rng(3)
    lo, hi = s.joint_range[:, 0], s.joint_range[:, 1]
    for k in range(20):
        s.set_arm_target(rng.uniform(lo, hi))
        s.set_gripper(rng.uniform(0, 1))
        s.set_wrist(WRIST_START + rng.uniform([-1.2, -0.4, -0.1], [0.0, 0.4, 0.3]))
        if k == 10:
            s.release_cup()
        for _ in range(50):
            s.step_control()
    print(f"10 s of random bounded control: warnings {s.warnings() or 'none'}")


class _Hold:
    """A policy that holds its start posture (the episode runner and physics without a ProMP)."""

    declined = False

    def reset(self, *, q0, dt):
        self.q0 = np.array(q0, dtype=float)

    def act(self, obs):
        from handover_sim.sim.task import Action
        return Action(q_target=self.q0.copy(), gripper=0.0)


def _timed(cls, name, acc, key):
    """Wrap method ``name`` of ``cls`` so that its CPU time adds to ``acc[key]``; returns an undo."""
    f = getattr(cls, name)

    def wrapper(*a, **k):
        t0 = time.process_time()
        try:
            return f(*a, **k)
        finally:
            acc[key] = acc.get(key, 0.0) + time.process_time() - t0
            acc[key + " calls"] = acc.get(key + " calls", 0) + 1

    setattr(cls, name, wrapper)
    return lambda: setattr(cls, name, f)


def continuous_breakdown(scene, motion, policy, ep_cfg, rng) -> dict:
    """CPU time (s) of one episode of the continuous policy by part: the phase resampling rounds,
    the online update and the re-plan prediction, the execution (start + command), the rest of
    the policy, and the runner with the physics."""
    from handover_sim.policy.phase import Continuous
    from handover_sim.promp.infer import OnlinePredictor
    from handover_sim.sim.episode import run_episode

    acc: dict = {"policy": 0.0}
    ex = type(policy.execution)
    undo = [_timed(Continuous, "_resample", acc, "resampling"),
            _timed(OnlinePredictor, "update", acc, "update"),
            _timed(OnlinePredictor, "predict", acc, "predict"),
            _timed(Continuous, "update", acc, "phase"),
            _timed(ex, "start", acc, "execution"), _timed(ex, "command", acc, "execution"),
            _timed(type(policy), "act", acc, "policy")]
    try:
        t0 = time.process_time()
        res = run_episode(scene, motion, policy, config=ep_cfg, rng=rng)
        cpu = time.process_time() - t0
    finally:
        for u in undo:
            u()
    pol = acc["policy"]
    acc["rest of the policy"] = pol - acc["phase"] - acc["execution"]
    acc["rest of the phase estimator"] = acc["phase"] - acc["resampling"] - acc["update"] - acc["predict"]
    acc["runner and physics"] = cpu - pol
    acc["steps"] = res.t.shape[0]
    return acc


def episode_figures(demos_path: str, folds: list[int], repeats: int, representation: str = "joint") -> None:
    """Real-time factor of whole episodes (policy included) beside bare mj_step, per fold."""
    from threadpoolctl import threadpool_limits

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_policy, fold_seed, fold_setup
    from handover_sim.experiments.handover.folds import STREAM_EPISODE, episode_seed, sensor_noise
    from handover_sim.policy import POLICY_NAMES
    from handover_sim.sim.episode import TaskConfig, run_episode
    from handover_sim.sim.scene import HandoverScene

    import mujoco  # after handover_sim.sim, which selects MUJOCO_GL=egl when unset

    demos = DemoSet.load(demos_path)
    from handover_sim.sim.ik import ArmKinematics

    cfg = LoocvConfig(representation=representation)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    rows = {}
    parts: list[dict] = []
    with threadpool_limits(limits=1):
        for fold in folds:
            _, _, model, motion, occl = fold_setup(demos, fold, cfg, scene=scene, kinematics=kin)
            ep_cfg = TaskConfig(obs_noise_std=sensor_noise(cfg), occlusion=occl)
            for name in ("online-continuous", "online-paper", "hold"):
                for _ in range(repeats):
                    pol = _Hold() if name == "hold" else fold_policy(name, model, motion, cfg, fold,
                                                                       joint_range=scene.joint_range,
                                                                       kinematics=kin)
                    t0, c0 = time.perf_counter(), time.process_time()
                    res = run_episode(scene, motion, pol, config=ep_cfg,
                                      rng=(fold_seed(cfg.seed, fold, STREAM_EPISODE + len(POLICY_NAMES))
                                           if name == "hold" else episode_seed(cfg, fold, name)))
                    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                    sim = res.t.shape[0] * res.dt
                    rows.setdefault(name, []).append((sim / wall, float(res.policy_ms.sum()) / 1e3 / wall,
                                                      res.outcome, sim / max(cpu, 1e-9)))
            # one more continuous episode, timed by part (not counted above)
            pol = fold_policy("online-continuous", model, motion, cfg, fold, joint_range=scene.joint_range,
                              kinematics=kin)
            parts.append(continuous_breakdown(scene, motion, pol, ep_cfg,
                                              episode_seed(cfg, fold, "online-continuous")))
            # bare mj_step over the same simulated time (cup in hand, arm at rest)
            n = int(round(res.t.shape[0] * res.dt / scene.model.opt.timestep))
            for _ in range(repeats):
                scene.reset()
                t0, c0 = time.perf_counter(), time.process_time()
                mujoco.mj_step(scene.model, scene.data, nstep=n)
                wall, cpu = time.perf_counter() - t0, time.process_time() - c0
                rows.setdefault("bare mj_step", []).append(
                    (n * scene.model.opt.timestep / wall, 0.0, "", n * scene.model.opt.timestep / max(cpu, 1e-9)))
    print(f"episode loop, {representation} representation, nominal LOOCV folds {folds} of {demos_path} "
          f"({repeats} repeat(s) each), one "
          f"BLAS thread; real-time factor = simulated s / wall s  (issue target >= 50x, continuous); "
          f"beside it simulated s / CPU s of this process (the same figure on an idle core; on a "
          f"loaded machine the wall figure also counts the time other jobs held the core)")
    for name, v in rows.items():
        rtf = np.array([r[0] for r in v])
        share = np.array([r[1] for r in v])
        cpu = np.array([r[3] for r in v])
        outs = sorted({r[2] for r in v if r[2]})
        print(f"  {name:<18s} median {np.median(rtf):6.1f}x (min {rtf.min():.1f}, max {rtf.max():.1f}), "
              f"CPU {np.median(cpu):6.1f}x"
              + (f"   policy {np.median(share) * 100:4.1f}% of the wall time, outcomes {outs}"
                 if name not in ("bare mj_step", "hold") else ""))
    keys = ("resampling", "update", "predict", "rest of the phase estimator", "execution", "rest of the policy",
            "runner and physics")
    per_step = {k: float(np.median([p[k] / p["steps"] for p in parts])) * 1e3 for k in keys}
    calls = float(np.median([p["resampling calls"] for p in parts]))
    per_call = float(np.median([p["resampling"] / max(p["resampling calls"], 1) for p in parts])) * 1e3
    print("  online-continuous, CPU ms per control step by part (median over the folds): "
          + ", ".join(f"{k} {v:.3f}" for k, v in per_step.items())
          + f"; total {sum(per_step.values()):.3f} ms (resampling: {calls:.0f} rounds of {per_call:.2f} ms "
          f"per episode)")


def figure_figures(demos_path: str, repeats: int) -> None:
    """CPU of `handover-sim run`'s own work after its LOOCV: the Fig. 7 analogs of the three shown
    folds, the phase-posterior figure and the video (ffmpeg's CPU included), on artifacts of those
    folds run here first (task representation, the defaults)."""
    import resource
    import tempfile
    from pathlib import Path

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, run_fold
    from handover_sim.experiments.handover.figures import (choose_folds, plot_fig7, plot_phase_posterior,
                                                           render_fold_video)

    def cpu():  # this process and its finished children (the video's ffmpeg)
        ch = resource.getrusage(resource.RUSAGE_CHILDREN)
        return time.process_time() + ch.ru_utime + ch.ru_stime

    demos = DemoSet.load(demos_path)
    cfg = LoocvConfig()
    shown = choose_folds(demos)
    arts = {f: run_fold(demos, f, cfg, keep_artifacts=True).artifacts for f in sorted(set(shown.values()))}
    rows = {"fig7 x3": [], "phase posterior": [], "video": []}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        for _ in range(repeats):
            c = cpu()
            for label, f in shown.items():
                plot_fig7(arts[f], out / f"fig7_{label}.png")
            c1 = cpu()
            plot_phase_posterior(arts[shown["median"]], out / "posterior.png")
            c2 = cpu()
            render_fold_video(arts[shown["median"]], out / "video.mp4", config=cfg)
            c3 = cpu()
            for k, v in zip(rows, (c1 - c, c2 - c1, c3 - c2)):
                rows[k].append(v)
    print(f"handover-sim run's figures and video, folds {shown} of {demos_path}, CPU s (median of {repeats}): "
          + ", ".join(f"{k} {np.median(v):.2f} (min {min(v):.2f}, max {max(v):.2f})" for k, v in rows.items()))


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--sim-seconds", type=float, default=5.0)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--physics", action="store_true", help="also print drift, tracking, slip, warnings")
    p.add_argument("--episodes", default=None, metavar="DEMOS.npz",
                   help="also time whole closed-loop episodes of these demos' LOOCV folds")
    p.add_argument("--folds", default="0,7,14", help="folds of --episodes (comma-separated)")
    p.add_argument("--representation", default="joint", help="interaction model of --episodes: joint or task")
    p.add_argument("--episodes-only", action="store_true", help="only the episode figures")
    p.add_argument("--figures", default=None, metavar="DEMOS.npz",
                   help="only the CPU of handover-sim run's figures and video on these demos' shown folds")
    a = p.parse_args(argv)
    if a.figures:
        figure_figures(a.figures, a.repeats)
        return
    if a.episodes:
        episode_figures(a.episodes, [int(f) for f in a.folds.split(",")], max(1, min(a.repeats, 3)),
                        a.representation)
        if a.episodes_only:
            return
    if a.physics:
        physics_figures()

    # handover_sim.sim first: it selects MUJOCO_GL=egl when unset, which only counts before mujoco's import
    from handover_sim.sim.render import Overlay, Renderer
    from handover_sim.sim.scene import CUP_OFFSET_IN_WRIST, HandoverScene

    import mujoco

    scene = HandoverScene()
    rtf_free = []
    for _ in range(a.repeats):
        scene.reset()
        rtf_free.append(_physics_rtf(scene, a.sim_seconds))
    # cup in the closed gripper: place the hand so the cup sits between the open jaws at the grasp
    # seed pose, close, release (more contacts: 4 pad contacts with elliptic cones)
    from handover_sim.sim.scene import GRASP_SEED_Q

    rtf_grasp = []
    for _ in range(a.repeats):
        scene.reset()
        scene.data.qpos[scene.arm_qpos_adr] = GRASP_SEED_Q
        scene.set_arm_target(GRASP_SEED_Q)
        mujoco.mj_forward(scene.model, scene.data)
        scene.set_wrist(scene.site_pos("grasp") - CUP_OFFSET_IN_WRIST.pos)
        scene.place_cup_in_hand()
        scene.set_gripper(1.0)
        scene.step(250)
        scene.release_cup()
        rtf_grasp.append(_physics_rtf(scene, a.sim_seconds))
        held = scene.cup_in_gripper()
    fps = []
    with Renderer(scene, width=640, height=480) as r:
        r.render("overview")  # warm-up
        for _ in range(a.repeats):
            wall = 0.0
            for _ in range(a.frames):
                scene.step(20)  # 25 fps video: 0.04 s of physics per frame (not timed)
                t0 = time.perf_counter()
                r.render("overview")
                wall += time.perf_counter() - t0
            fps.append(a.frames / wall)
        # the video's overlays: a 600-row wrist path as a sphere per row (as the video drew it before)
        # and as a tube through every 4th row (a capsule per frame interval, as it draws it now)
        u = np.linspace(0.0, 1.0, 600)
        path = np.c_[0.65 + 0.3 * u, 0.15 * np.sin(3 * u), 1.0 + 0.2 * u]
        overlay_ms = {}
        for label, ov in (("none", None), ("600 spheres", [Overlay(path, radius=0.008)]),
                          ("tube of 150 capsules", [Overlay(path[::4], radius=0.008, path=True)])):
            cpu = []
            for _ in range(a.repeats):
                c0 = time.process_time()  # the software renderer's own threads included
                for _ in range(max(1, a.frames // 4)):
                    r.render("overview", overlays=ov)
                cpu.append((time.process_time() - c0) / max(1, a.frames // 4) * 1e3)
            overlay_ms[label] = float(np.median(cpu))
    print(f"model: nq={scene.model.nq} nv={scene.model.nv} ngeom={scene.model.ngeom} "
          f"timestep={scene.model.opt.timestep} s, {scene.n_substeps} substeps per 0.01 s control step")
    print(f"physics real-time factor (cup in hand, arm holding home): median {np.median(rtf_free):.0f}x "
          f"(min {min(rtf_free):.0f}, max {max(rtf_free):.0f}, {a.repeats} x {a.sim_seconds} s)")
    print(f"physics real-time factor (cup held in the closed gripper): median {np.median(rtf_grasp):.0f}x "
          f"(min {min(rtf_grasp):.0f}, max {max(rtf_grasp):.0f}; cup still in gripper: {held})")
    print(f"render 640x480 overview (update_scene + render + read-back): median {np.median(fps):.1f} fps "
          f"(min {min(fps):.1f}, max {max(fps):.1f}, {a.repeats} x {a.frames} frames)")
    print("render 640x480 overview with overlays, CPU ms per frame of this process (median of repeats): "
          + ", ".join(f"{k} {v:.1f}" for k, v in overlay_ms.items()))
    print(f"warnings: {scene.warnings() or 'none'}")


if __name__ == "__main__":
    main()
