"""Speed of the handover scene: physics real-time factor and render frames per second.

    python scripts/bench_sim.py [--repeats 5]

Prints medians over repeats of (a) the full scene stepped under a servo hold with the cup welded
to the hand (physics only; real-time factor = simulated seconds per wall second), (b) the same
while holding the cup in the closed gripper, and (c) offscreen frames per second at 640x480 from
the overview camera (update_scene + render + read-back). Figures only; nothing is asserted.
"""

from __future__ import annotations

import argparse
import os
import time

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402


def _physics_rtf(scene, seconds: float) -> float:
    n = int(round(seconds / scene.model.opt.timestep))
    t0 = time.perf_counter()
    scene.step(n)
    wall = time.perf_counter() - t0
    return seconds / wall


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--sim-seconds", type=float, default=5.0)
    p.add_argument("--frames", type=int, default=60)
    a = p.parse_args(argv)

    import mujoco

    from handover_sim.sim.render import Renderer
    from handover_sim.sim.scene import CUP_OFFSET_IN_WRIST, HandoverScene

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
            t0 = time.perf_counter()
            for _ in range(a.frames):
                scene.step(20)
                r.render("overview")
            fps.append(a.frames / (time.perf_counter() - t0))
    print(f"model: nq={scene.model.nq} nv={scene.model.nv} ngeom={scene.model.ngeom} "
          f"timestep={scene.model.opt.timestep} s, {scene.n_substeps} substeps per 0.01 s control step")
    print(f"physics real-time factor (cup in hand, arm holding home): median {np.median(rtf_free):.0f}x "
          f"(min {min(rtf_free):.0f}, max {max(rtf_free):.0f}, {a.repeats} x {a.sim_seconds} s)")
    print(f"physics real-time factor (cup held in the closed gripper): median {np.median(rtf_grasp):.0f}x "
          f"(min {min(rtf_grasp):.0f}, max {max(rtf_grasp):.0f}; cup still in gripper: {held})")
    print(f"render 640x480 overview (incl. 20 physics steps per frame): median {np.median(fps):.1f} fps "
          f"(min {min(fps):.1f}, max {max(fps):.1f}, {a.repeats} x {a.frames} frames)")
    print(f"warnings: {scene.warnings() or 'none'}")


if __name__ == "__main__":
    main()
