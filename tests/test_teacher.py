"""Tests of the IK teacher and the physics playback (handover_sim.sim.teacher)."""

import dataclasses

import mujoco
import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, UnreachableError
from handover_sim.sim import human, teacher
from handover_sim.sim.scene import HANDOVER_BOX, HOME_Q, HandoverScene


@pytest.fixture(scope="module")
def scene():
    return HandoverScene()


@pytest.fixture(scope="module")
def fast(scene):
    """The hardest case of the box: the fastest reach (2 s) to its nearest, lowest corner."""
    box = np.array(HANDOVER_BOX)
    cup = np.array([box[0, 0], box[1, 0], box[2, 0]])
    m = human.HumanMotion(place=cup - teacher.cup_offset_world(scene), duration=2.0, bulge=(0, 0.05, 0.1))
    return teacher.teach(m, scene=scene)


def grasp_pose(scene, q):
    d = mujoco.MjData(scene.model)
    mujoco.mj_resetDataKeyframe(scene.model, d, scene.home_key_id)
    d.qpos[scene.arm_qpos_adr] = q
    mujoco.mj_kinematics(scene.model, d)
    i = scene.site_id("grasp")
    return d.site_xpos[i].copy(), d.site_xmat[i].reshape(3, 3).copy()


def test_shapes_start_and_arrival(scene, fast):
    T = int(round(fast.motion.t_end / 0.01)) + 1
    assert fast.q.shape == (T, 7) and fast.wrist.shape == (T, 3) and fast.gripper.shape == (T,)
    np.testing.assert_allclose(fast.q[0], HOME_Q, atol=1e-12)
    np.testing.assert_allclose(fast.wrist[-1], fast.motion.place, atol=1e-12)
    assert np.all(fast.gripper == 0)  # open during the approach
    # at the arrival the grasp site is on the cup grasp pose (the gripper's half-turn symmetry allowed)
    p, r = grasp_pose(scene, fast.q[-1])
    p_goal, r_goal = teacher.grasp_target(scene, fast.motion.place)
    assert np.linalg.norm(p - p_goal) < 0.002
    np.testing.assert_allclose(r, r_goal, atol=0.01)
    np.testing.assert_allclose(p_goal, fast.motion.place + teacher.cup_offset_world(scene))
    # the approach axis of the gripper is world +x (the robot comes from the -x side)
    np.testing.assert_allclose(r[:, 2], [1, 0, 0], atol=0.01)


def test_within_joint_range_and_velocity_limits_and_smooth(scene, fast):
    q = np.vstack([fast.q, fast.hold_q])
    assert np.all(q >= scene.joint_range[:, 0]) and np.all(q <= scene.joint_range[:, 1])
    v = np.abs(np.diff(q, axis=0)) / 0.01
    assert np.all(v <= 0.9 * scene.velocity_limits + 1e-9)  # the IK's VelocityLimit (90 %)
    a = np.abs(np.diff(q, 2, axis=0)) / 0.01**2
    assert a.max() <= teacher.TeachConfig().max_joint_accel


def test_robot_shares_the_human_phase(scene):
    """Same place at 2 s and at 5 s: the joint trajectories agree at equal phase, i.e. the robot's
    motion is a function of the human's progress (up to the one-step IK tracking lag)."""
    place = np.array([0.8, 0.05, 1.1]) - teacher.cup_offset_world(scene)
    a = teacher.teach(human.HumanMotion(place=place, duration=2.0), scene=scene)
    b = teacher.teach(human.HumanMotion(place=place, duration=5.0), scene=scene)
    for z in (0.25, 0.5, 0.75, 1.0):
        # 1e-3 rad: the lag of a one-QP-per-step tracker differs by a few 1e-4 rad between speeds
        np.testing.assert_allclose(a.q[int(round(z * 200))], b.q[int(round(z * 500))], atol=1e-3)
    # the robot starts at rest with the human (minimum jerk: the human covers 1.2e-6 of its path
    # in the first 10 ms, the robot a like fraction of its joint path) and stops when it arrives
    assert np.abs(a.q[1] - HOME_Q).max() < 1e-5 and np.abs(a.q[100] - HOME_Q).max() > 0.05
    assert np.abs(a.q[-1] - a.q[-2]).max() < 1e-5


def test_deterministic(scene):
    m = human.sample_motion(5, cup_offset=teacher.cup_offset_world(scene))
    a, b = teacher.teach(m, scene=scene), teacher.teach(m, scene=scene)
    np.testing.assert_array_equal(a.q, b.q)


def test_unreachable_place_is_rejected_with_a_reason(scene):
    m = human.HumanMotion(place=np.array([0.45, 0.0, 1.0]) - teacher.cup_offset_world(scene), duration=3.0)
    with pytest.raises(UnreachableError, match="unreachable"):
        teacher.teach(m, scene=scene)
    with pytest.raises(InvalidInputError):
        teacher.teach("not a motion", scene=scene)


def test_playback_takes_and_holds_the_cup(scene, fast):
    r = teacher.playback(fast, scene)
    assert r.ok, r
    assert r.reason == ""
    assert not scene.cup_attached and scene.cup_in_gripper()  # held by friction alone
    assert r.info["arrival_grasp_error_m"] < 0.005
    assert r.info["cup_drop_m"] < 0.01
    assert r.info["peak_joint_speed_ratio_physics"] < 1.0
    assert r.info["controller_clips"] == 0
    # the weld was released 0.1 s after both fingers touched, shortly after the arrival
    assert fast.motion.t_end < r.info["release_time_s"] < fast.motion.t_end + 0.6


def test_playback_detects_failures(scene, fast):
    never_closes = dataclasses.replace(fast, hold_gripper=np.zeros_like(fast.hold_gripper))
    r = teacher.playback(never_closes, scene)
    assert not r.ok and r.reason == "timeout"
    # the gripper opens again 0.5 s after the arrival: the cup falls once the human has let go
    g = fast.hold_gripper.copy()
    g[50:] = 0.0
    r = teacher.playback(dataclasses.replace(fast, hold_gripper=g), scene)
    assert not r.ok and r.reason == "dropped"
    # a robot that stays home while the human brings the cup: the hand reaches the gripper
    home = dataclasses.replace(fast, q=np.repeat(HOME_Q[None], len(fast.t), axis=0),
                               hold_q=np.repeat(HOME_Q[None], len(fast.hold_q), axis=0))
    r = teacher.playback(home, scene)
    assert not r.ok and r.reason == "timeout"
    # a robot taught for a place 12 cm further out: the gripper ends in the human's hand
    far = teacher.teach(dataclasses.replace(fast.motion, place=fast.motion.place + [0.12, 0, 0]), scene=scene)
    r = teacher.playback(dataclasses.replace(far, wrist=fast.wrist, hold_wrist=fast.hold_wrist), scene)
    # the fingers ram the cup the hand holds (welded to it) before they reach the hand: the rebound
    # drives a joint past its speed limit, which the task ends the episode on
    assert not r.ok and r.reason == "limit_violation"
    assert r.info["early_finger_cup_contact_steps"] > 0
