"""Physics of the handover scene (issue 3): compile, stability, servo tracking, reach, grasp, determinism."""

from __future__ import annotations

import itertools
from pathlib import Path

import mujoco
import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, ShapeError, UnknownNameError
from handover_sim.sim.scene import (
    ARM_JOINTS,
    ASSETS_DIR,
    CUP_OFFSET_IN_WRIST,
    GRASP_SEED_Q,
    HANDOVER_BOX,
    HOME_Q,
    WRIST_START,
    HandoverScene,
    human_pose,
)
from handover_sim.sim.ik import solve_site_ik

# ---------------------------------------------------------------------------------------- helpers


def ik_grasp(s: HandoverScene, p_target, R_target, q0):
    r = solve_site_ik(s, p_target, R_target, q0)
    return r.q, r.error


def drive(s: HandoverScene, qa, qb, duration: float) -> None:
    """Smoothstep joint-space interpolation of the servo targets from qa to qb."""
    n = int(round(duration / s.control_dt))
    for k in range(n):
        a = (k + 1) / n
        a = a * a * (3.0 - 2.0 * a)
        s.set_arm_target(qa + a * (qb - qa))
        s.step_control()


def hold(s: HandoverScene, duration: float) -> None:
    for _ in range(int(round(duration / s.control_dt))):
        s.step_control()


@pytest.fixture(scope="module")
def scene() -> HandoverScene:
    return HandoverScene()


@pytest.fixture()
def s(scene: HandoverScene) -> HandoverScene:
    scene.reset()
    return scene


# ------------------------------------------------------------------------------------- compiling


@pytest.mark.parametrize("name", ["iiwa14.xml", "gripper.xml", "human.xml", "cup.xml", "scene.xml"])
def test_every_asset_compiles(name):
    m = mujoco.MjModel.from_xml_path(str(ASSETS_DIR / name))
    d = mujoco.MjData(m)
    mujoco.mj_step(m, d, nstep=10)
    assert all(int(d.warning[i].number) == 0 for i in range(len(d.warning)))


def test_all_assets_listed():
    assert {p.name for p in Path(ASSETS_DIR).glob("*.xml")} == {
        "iiwa14.xml", "gripper.xml", "human.xml", "cup.xml", "scene.xml"}


def test_handles_and_limits(s):
    assert s.control_dt == 0.01 and s.n_substeps == 5
    assert s.model.opt.timestep == 0.002
    assert s.model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_array_equal(s.velocity_limits, [1.4835, 1.4835, 1.7453, 1.3090, 2.2689, 2.3562, 2.3562])
    np.testing.assert_array_equal(s.torque_limits, [320, 320, 176, 176, 110, 40, 40])
    np.testing.assert_allclose(s.joint_range[:, 1], [2.96706, 2.0944, 2.96706, 2.0944, 2.96706, 2.0944, 3.05433])
    np.testing.assert_array_equal(s.joint_range[:, 0], -s.joint_range[:, 1])
    assert {"overview", "side"} <= set(s.camera_names)
    assert s.model.vis.global_.offwidth >= 1280 and s.model.vis.global_.offheight >= 720
    np.testing.assert_allclose(s.site_pos("robot_mount"), [0, 0, 0.75])


def test_reset_state(s):
    np.testing.assert_allclose(s.arm_qpos(), HOME_Q, atol=1e-12)
    assert s.cup_attached
    np.testing.assert_allclose(s.site_pos("wrist"), WRIST_START)
    np.testing.assert_allclose(s.site_pos("cup_grasp"), CUP_OFFSET_IN_WRIST.apply(np.zeros(3)) + WRIST_START)
    np.testing.assert_allclose(s.site_xmat("cup_grasp"), CUP_OFFSET_IN_WRIST.mat, atol=1e-12)
    # grasp orientation: approach +x, jaws along y
    np.testing.assert_allclose(CUP_OFFSET_IN_WRIST.mat[:, 2], [1, 0, 0])
    assert s.gripper_opening() == pytest.approx(0.122)
    assert not s.robot_human_contact() and not s.robot_table_contact()
    assert s.finger_cup_contacts() == (False, False)


def test_mink_configuration_works(s):
    import mink

    cfg = mink.Configuration(s.model)
    cfg.update(s.data.qpos)
    T = cfg.get_transform_frame_to_world("iiwa14/gripper/grasp", "site")
    np.testing.assert_allclose(T.translation(), s.site_pos("grasp"), atol=1e-9)


# ---------------------------------------------------------------------------------------- physics


def test_random_bounded_control_10s_no_warnings(s):
    rng = np.random.default_rng(3)
    lo, hi = s.joint_range[:, 0], s.joint_range[:, 1]
    for k in range(20):  # a new random target every 0.5 s for 10 s
        s.set_arm_target(rng.uniform(lo, hi))
        s.set_gripper(rng.uniform(0, 1))
        s.set_wrist(WRIST_START + rng.uniform([-1.2, -0.4, -0.1], [0.0, 0.4, 0.3]))
        if k == 10:
            s.release_cup()  # the cup falls and bounces on the floor from here on
        for _ in range(50):
            s.step_control()
        assert s.warnings() == {}, f"after {s.time:.2f} s"
        assert np.all(np.isfinite(s.data.qpos)) and np.all(np.abs(s.data.qvel) < 100)
    assert s.time == pytest.approx(10.0)


def test_home_drift_below_1mm(s):
    s.set_arm_target(HOME_Q)
    p0 = s.site_pos("flange")
    hold(s, 5.0)
    assert np.linalg.norm(s.site_pos("flange") - p0) < 1e-3
    assert s.warnings() == {}


@pytest.mark.parametrize("j", range(7))
def test_joint_step_tracked(s, j):
    q_t = HOME_Q.copy()
    q_t[j] += 0.2
    s.set_arm_target(q_t)
    peak = np.zeros(7)
    for _ in range(100):  # 1 s
        s.step_control()
        peak = np.maximum(peak, np.abs(s.arm_torque()))
    assert abs(s.arm_qpos()[j] - q_t[j]) < 0.01
    assert np.all(np.abs(s.arm_qpos() - q_t) < 0.01)
    # the servo torques never exceed the iiwa's limits (forcerange in the MJCF)
    assert np.all(peak <= s.torque_limits + 1e-9)
    assert s.warnings() == {}


def _reach_points():
    corners = list(itertools.product(*HANDOVER_BOX))
    return corners + [tuple(HANDOVER_BOX.mean(axis=1))]


@pytest.mark.parametrize("p", _reach_points(), ids=lambda p: "%.2f,%.2f,%.2f" % p)
def test_handover_box_reachable_in_grasp_orientation(s, p):
    """Corners and centre of HANDOVER_BOX: IK converges with the gripper in the grasp orientation,
    within the joint limits, and the open gripper at the grasp pose touches neither person nor cup."""
    s.set_wrist(np.array(p) - CUP_OFFSET_IN_WRIST.pos)
    s.place_cup_in_hand()
    R = s.site_xmat("cup_grasp")
    q, err = ik_grasp(s, s.site_pos("cup_grasp"), R, GRASP_SEED_Q)
    assert err < 1e-5
    lo, hi = s.joint_range[:, 0], s.joint_range[:, 1]
    assert np.all(q > lo + 0.02) and np.all(q < hi - 0.02), q  # not pinned at a limit
    s.data.qpos[s.arm_qpos_adr] = q
    mujoco.mj_forward(s.model, s.data)
    assert not s.robot_human_contact()
    assert not s.robot_table_contact()
    assert s.finger_cup_contacts() == (False, False)  # the open jaws pass around the cup


def run_grasp(s: HandoverScene, place, move=(0.0, 0.0, 0.2)):
    """Human holds the cup at ``place`` (cup_grasp, world); the arm comes from -x with open jaws,
    closes, the weld is released and the arm moves ``move`` (m) in 1 s, then holds for 1 s.

    Returns (max slip of the cup in the gripper frame over the 2 s (m), final displacement of the
    grasp site (3,), finger contacts at the end, in_gripper, human contact seen).
    """
    s.set_wrist(np.asarray(place) - CUP_OFFSET_IN_WRIST.pos)
    s.place_cup_in_hand()
    R, p = s.site_xmat("cup_grasp"), s.site_pos("cup_grasp")
    # pre-grasp: 6 cm back along the approach axis and 10 cm away from the shoulder height (a pure
    # 12 cm back-off is beyond the elbow limit at the near side of the box)
    up = 1.0 if p[2] >= 1.11 else -1.0
    q_pre, e1 = ik_grasp(s, p - 0.06 * R[:, 2] + [0.0, 0.0, 0.10 * up], R, GRASP_SEED_Q)
    q_g, e2 = ik_grasp(s, p, R, q_pre)
    q_up, e3 = ik_grasp(s, p + np.asarray(move), R, q_g)
    assert max(e1, e2, e3) < 1e-5
    human = False
    drive(s, HOME_Q, q_pre, 1.5)
    drive(s, q_pre, q_g, 1.0)
    hold(s, 0.3)
    human |= s.robot_human_contact()
    assert np.linalg.norm(s.site_pos("grasp") - p) < 0.005  # tracking before closing
    s.set_gripper(1.0)
    hold(s, 0.5)
    s.release_cup()

    def rel():
        Rg = s.site_xmat("grasp")
        return Rg.T @ (s.site_pos("cup") - s.site_pos("grasp"))

    r0 = rel()
    slip = 0.0
    for k in range(200):  # 2 s: move in the first second, hold in the second
        a = min(1.0, (k + 1) / 100)
        a = a * a * (3.0 - 2.0 * a)
        s.set_arm_target(q_g + a * (q_up - q_g))
        s.step_control()
        slip = max(slip, float(np.linalg.norm(rel() - r0)))
        human |= s.robot_human_contact()
    return slip, s.site_pos("grasp") - p, s.finger_cup_contacts(), s.cup_in_gripper(), human


@pytest.mark.parametrize("place", [tuple(HANDOVER_BOX.mean(axis=1)), (0.67, 0.13, 1.02), (0.93, -0.13, 1.18)],
                         ids=["centre", "near-low", "far-high"])
def test_grasp_holds_cup_by_friction(s, place):
    slip, moved, contacts, in_gripper, human = run_grasp(s, place)
    assert not human
    assert np.linalg.norm(moved - [0, 0, 0.2]) < 0.01  # the arm really moved 20 cm up
    assert contacts == (True, True)
    assert in_gripper
    assert slip < 0.02  # the criterion (measured: < 1 mm, see assets/README.md)
    assert s.cup_height() > 1.1  # not dropped
    assert s.warnings() == {}


def test_released_cup_falls_without_gripper(s):
    h0 = s.cup_height()
    s.release_cup()
    assert not s.cup_attached
    hold(s, 0.2)
    assert s.cup_height() < h0 - 0.15  # free fall of 0.2 s drops 0.196 m; nothing holds it


def test_weld_carries_cup_with_wrist(s):
    target = WRIST_START + np.array([-0.3, 0.1, 0.1])
    for a in np.linspace(0, 1, 101)[1:]:
        s.set_wrist(WRIST_START + a * (target - WRIST_START))
        s.step_control()
    hold(s, 0.5)
    np.testing.assert_allclose(s.site_pos("cup_grasp"), CUP_OFFSET_IN_WRIST.apply(np.zeros(3)) + target, atol=1e-3)


def test_determinism_bit_identical():
    rng = np.random.default_rng(7)
    seq = [(rng.uniform(-0.5, 0.5, 7) + HOME_Q, rng.uniform(), rng.uniform(-0.2, 0.2, 3)) for _ in range(30)]
    out = []
    for _ in range(2):
        sc = HandoverScene()
        for k, (q, g, dw) in enumerate(seq):
            sc.set_arm_target(q)
            sc.set_gripper(g)
            sc.set_wrist(WRIST_START + dw)
            if k == 15:
                sc.release_cup()
            for _ in range(5):
                sc.step_control()
        out.append(sc.data.qpos.copy())
    assert out[0].tobytes() == out[1].tobytes()


def test_robot_human_contact_detected(s):
    # put the person's hand right on the gripper
    s.set_wrist(s.site_pos("grasp") + np.array([0.02, 0.0, 0.0]))
    mujoco.mj_forward(s.model, s.data)
    assert s.robot_human_contact()


def test_robot_table_contact_detected(s):
    q = HOME_Q.copy()
    q[1], q[3] = 2.0, -2.0  # fold the arm forward and down so the flange hits the pedestal
    s.data.qpos[s.arm_qpos_adr] = q
    mujoco.mj_forward(s.model, s.data)
    assert s.robot_table_contact()


# ----------------------------------------------------------------------------------- human model


def test_human_arm_chain_lengths():
    for w in [WRIST_START, (0.8, 0.0, 1.1), (0.7, -0.15, 1.0), (1.0, 0.15, 1.2), (1.5, 0.3, 0.9)]:
        hp = human_pose(w)
        assert np.linalg.norm(hp.elbow - hp.shoulder) == pytest.approx(0.30, abs=1e-9)
        assert np.linalg.norm(hp.wrist - hp.elbow) == pytest.approx(0.27, abs=1e-9)
        assert hp.torso_pos[0] >= hp.wrist[0] + 0.25  # the person stands behind the hand
        assert hp.elbow[2] < hp.shoulder[2]  # elbow down


# ------------------------------------------------------------------------------------- bad input


def test_unknown_names_list_valid(s):
    with pytest.raises(UnknownNameError, match="cup_grasp") as e:
        s.site_pos("nope")
    assert "grasp" in e.value.valid
    with pytest.raises(UnknownNameError, match="joint1"):
        s.joint_id("joint9")
    with pytest.raises(UnknownNameError, match="overview"):
        s.camera_id("top")
    assert s.joint_id("joint3") == s.arm_joint_ids[2]
    assert [s.joint_id(j) for j in ARM_JOINTS] == list(s.arm_joint_ids)


def test_bad_inputs(s):
    with pytest.raises(ShapeError):
        s.set_arm_target(np.zeros(6))
    with pytest.raises(InvalidInputError):
        s.set_arm_target(np.full(7, np.nan))
    with pytest.raises(ShapeError):
        s.set_wrist([1.0, 2.0])
    with pytest.raises(InvalidInputError):
        s.set_gripper(float("inf"))
    with pytest.raises(InvalidInputError):
        s.step(0)
    q = np.full(7, 10.0)
    s.set_arm_target(q)
    np.testing.assert_allclose(s.data.ctrl[s.arm_actuator_ids], s.joint_range[:, 1])
    assert np.all(q == 10.0)  # caller's array untouched
    s.set_gripper(3.0)
    assert s.data.ctrl[s.gripper_actuator_id] == 1.0


def test_solve_site_ik_bad_input_and_unreachable(s):
    with pytest.raises(ShapeError):
        solve_site_ik(s, np.zeros(3), np.eye(2), GRASP_SEED_Q)
    with pytest.raises(ShapeError):
        solve_site_ik(s, np.zeros(3), np.eye(3), np.zeros(6))
    with pytest.raises(UnknownNameError):
        solve_site_ik(s, np.zeros(3), np.eye(3), GRASP_SEED_Q, site="nose")
    # 3 m away: out of reach, the residual says so
    far = solve_site_ik(s, np.array([3.0, 0.0, 1.0]), CUP_OFFSET_IN_WRIST.mat, GRASP_SEED_Q, iters=100)
    assert far.error > 1.0
    q0 = GRASP_SEED_Q.copy()
    qpos0 = s.data.qpos.copy()
    solve_site_ik(s, np.array([0.8, 0.0, 1.1]), CUP_OFFSET_IN_WRIST.mat, q0)
    assert np.array_equal(q0, GRASP_SEED_Q) and np.array_equal(s.data.qpos, qpos0)  # nothing mutated


def test_site_pose_at_is_forward_kinematics_and_leaves_the_state_alone(s):
    rng = np.random.default_rng(3)
    q = rng.uniform(-1.0, 1.0, 7)
    qpos_before = s.data.qpos.copy()
    pos, mat = s.site_pose_at(q)
    assert np.array_equal(s.data.qpos, qpos_before)
    d = mujoco.MjData(s.model)
    d.qpos[s.arm_qpos_adr] = q
    mujoco.mj_kinematics(s.model, d)
    sid = s.site_id("grasp")
    assert np.allclose(pos, d.site_xpos[sid], atol=1e-12)
    assert np.allclose(mat, d.site_xmat[sid].reshape(3, 3), atol=1e-12)
    # the rotational Jacobian predicts the orientation change of a small joint step
    s.reset()
    J = s.site_jacobian("grasp", rotation=True)
    assert J.shape == (6, 7) and np.allclose(J[:3], s.site_jacobian("grasp"))
    q0 = s.arm_qpos()
    dq = 1e-6 * rng.standard_normal(7)
    _, R0 = s.site_pose_at(q0)
    _, R1 = s.site_pose_at(q0 + dq)
    W = R1 @ R0.T - np.eye(3)  # ~ skew(J_rot dq) for a small step
    w = np.array([W[2, 1], W[0, 2], W[1, 0]])
    assert np.allclose(w, J[3:] @ dq, atol=1e-10)
    with pytest.raises(InvalidInputError):
        s.site_pose_at(np.zeros(6))
