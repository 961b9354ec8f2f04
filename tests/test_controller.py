"""Tests of the joint-trajectory controller (handover_sim.sim.controller)."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.sim.controller import JointTrajectoryController

RANGE = np.array([[-2.96706, 2.96706], [-2.0944, 2.0944]] * 3 + [[-3.05433, 3.05433]])
VEL = np.array([1.4835, 1.4835, 1.7453, 1.3090, 2.2689, 2.3562, 2.3562])
DT = 0.01


def ctrl(**kw):
    return JointTrajectoryController(joint_range=RANGE, velocity_limits=VEL, control_dt=DT, **kw)


def test_smooth_trajectory_passes_unchanged():
    t = np.arange(301) * DT
    q = 0.3 * np.sin(np.outer(t, np.ones(7)))  # 0.3 rad/s peak: well inside every limit
    c = ctrl()
    qc, g = c.track(q)
    np.testing.assert_allclose(qc, q, atol=1e-12)
    assert c.n_clipped_ == 0 and np.all(g == 0)


def test_jump_becomes_ramp_within_velocity_limits():
    q = np.zeros((200, 7))
    q[50:] = 1.0  # a 1 rad step on every joint
    c = ctrl(velocity_scale=0.9)
    qc, _ = c.track(q)
    speed = np.abs(np.diff(qc, axis=0)) / DT
    assert np.all(speed <= 0.9 * VEL + 1e-9)
    # the step needs 1 / (0.9 * v) seconds per joint; the slowest (1.309 rad/s) takes 85 steps
    n_ramp = int(np.ceil(1.0 / (0.9 * VEL.min() * DT)))
    assert c.n_clipped_ == n_ramp - 1
    np.testing.assert_allclose(qc[-1], 1.0, atol=1e-12)


def test_range_is_kept():
    q = np.full((400, 7), 5.0)
    c = ctrl(range_margin=0.02)
    qc, _ = c.track(q, q0=np.zeros(7))
    assert np.all(qc <= RANGE[:, 1] - 0.02 + 1e-12)
    np.testing.assert_allclose(qc[-1], RANGE[:, 1] - 0.02)


def test_gripper_is_rate_limited():
    c = ctrl(gripper_rate=4.0)
    c.reset(np.zeros(7), gripper=0.0)
    gs = [c.step(np.zeros(7), 1.0).gripper for _ in range(30)]
    np.testing.assert_allclose(gs[:25], 0.04 * np.arange(1, 26), atol=1e-12)
    assert gs[-1] == 1.0
    assert c.step(np.zeros(7)).gripper == 1.0  # None keeps the last command


def test_does_not_mutate_inputs_and_validates():
    q = np.zeros((10, 7))
    q0 = q.copy()
    ctrl().track(q)
    np.testing.assert_array_equal(q, q0)
    with pytest.raises(ShapeError):
        ctrl().track(np.zeros((10, 6)))
    with pytest.raises(InvalidInputError):
        ctrl().track(np.full((10, 7), np.nan))
    with pytest.raises(InvalidInputError):
        ctrl().step(np.zeros(7))  # before reset
    with pytest.raises(InvalidInputError):
        JointTrajectoryController(joint_range=RANGE, velocity_limits=-VEL, control_dt=DT)
    with pytest.raises(ShapeError):
        JointTrajectoryController(joint_range=RANGE, velocity_limits=VEL[:3], control_dt=DT)
    with pytest.raises(InvalidInputError):
        JointTrajectoryController(joint_range=RANGE, velocity_limits=VEL, control_dt=0)


def test_from_scene_like_object():
    class S:
        joint_range, velocity_limits, control_dt = RANGE, VEL, DT
    c = JointTrajectoryController.from_scene(S(), velocity_scale=0.5)
    assert c.control_dt == DT and c.velocity_scale == 0.5
