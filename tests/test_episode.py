"""Closed-loop episode outcomes in physics, with scripted policies (no ProMP needed)."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError
from handover_sim.sim.episode import Action, Policy, TaskConfig, run_episode
from handover_sim.sim.human import HumanMotion, sample_motion
from handover_sim.sim.scene import HandoverScene
from handover_sim.sim.teacher import cup_offset_world, teach


class ReplayPolicy:
    """Replays a taught joint trajectory, closes at its end; optionally opens after the release."""

    def __init__(self, q, *, open_after_release=False):
        self.q = np.asarray(q)
        self.open_after_release = open_after_release
        self.declined = False

    def reset(self, *, q0, dt):
        self.k_close = None

    def act(self, obs):
        k = min(obs.step + 1, len(self.q) - 1)
        closing = obs.step + 1 >= len(self.q) - 1
        g = 1.0 if closing else 0.0
        if obs.cup_released and self.open_after_release:
            g = 0.0
        return Action(self.q[k], g)


class DecliningPolicy(ReplayPolicy):
    def act(self, obs):
        self.declined = True
        return Action(self.q[0], 0.0)


@pytest.fixture(scope="module")
def scene():
    return HandoverScene()


@pytest.fixture(scope="module")
def taught(scene):
    motion = sample_motion(3, duration_range=(2.5, 2.5), cup_offset=cup_offset_world(scene))
    return motion, teach(motion, scene=scene)


def test_replay_of_a_taught_demo_succeeds(scene, taught):
    motion, demo = taught
    res = run_episode(scene, motion, ReplayPolicy(demo.q), rng=0)
    assert res.outcome == "success", res.detail
    assert res.t_release is not None and res.t_release >= motion.t_end
    assert res.grasp_error < 0.005  # the teacher puts the grasp site on the cup (IK error < 0.1 mm)
    assert res.max_velocity_ratio < 1.0
    assert scene.warnings() == {}


def test_opening_the_gripper_after_release_drops_the_cup(scene, taught):
    motion, demo = taught
    res = run_episode(scene, motion, ReplayPolicy(demo.q, open_after_release=True), rng=0)
    assert res.outcome == "dropped", (res.outcome, res.detail)


def test_driving_into_the_human_is_detected(scene):
    # the human holds the cup out; after the arrival the robot sweeps its palm sideways into the hand
    from handover_sim.sim.ik import solve_site_ik
    from handover_sim.sim.scene import GRASP_SEED_Q

    wrist = np.array([0.9, 0.0, 1.05])
    motion = HumanMotion(place=wrist, duration=2.0)
    scene.reset()
    R = scene.site_xmat("cup_grasp").copy()
    beside = solve_site_ik(scene, wrist + [0.0, 0.2, 0.0], R, GRASP_SEED_Q, site="flange")
    onto = solve_site_ik(scene, wrist, R, beside.q, site="flange")  # the palm onto the hand
    assert beside.error < 1e-3 and onto.error < 1e-3
    beside, onto = beside.q, onto.q
    q = np.vstack([np.linspace(scene.arm_qpos(), beside, 150), np.repeat(beside[None], 100, 0),
                   np.linspace(beside, onto, 100)])
    res = run_episode(scene, motion, ReplayPolicy(q), rng=0)
    assert res.outcome == "human_contact", (res.outcome, res.detail)


def test_declined_movement_is_its_own_outcome(scene, taught):
    motion, demo = taught
    res = run_episode(scene, motion, DecliningPolicy(demo.q), rng=0)
    assert res.outcome == "declined"
    assert np.allclose(res.q_cmd, demo.q[0], atol=1e-9)  # the robot stayed at home


def test_episode_is_deterministic(scene, taught):
    motion, demo = taught
    cfg = TaskConfig(occlusion=(0.5, 0.8))
    a = run_episode(scene, motion, ReplayPolicy(demo.q), config=cfg, rng=7)
    b = run_episode(scene, motion, ReplayPolicy(demo.q), config=cfg, rng=7)
    assert a.outcome == b.outcome
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.wrist_obs, b.wrist_obs)
    occluded = (a.t >= 0.5) & (a.t < 0.8)
    assert np.isnan(a.wrist_obs[occluded]).all() and np.isfinite(a.wrist_obs[~occluded]).all()


def test_policy_protocol_is_checked(scene, taught):
    motion, _ = taught
    with pytest.raises(InvalidInputError, match="policy must have"):
        run_episode(scene, motion, object())
    assert isinstance(ReplayPolicy([np.zeros(7)]), Policy)
