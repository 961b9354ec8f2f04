"""Interaction-ProMP policies driven by synthetic observations (no physics)."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.geometry import so3_log
from handover_sim.policy import (
    CorrectionContext,
    EarlyAlignment,
    GraspServo,
    GripperRule,
    HandoverPolicy,
    PlanBlend,
    TerminalCorrection,
    TouchReflex,
    Waiting,
    arm_joint_range,
    fit_interaction_model,
    in_box,
    make_policy,
    window_length,
)
from handover_sim.policy.model import HAND_SET_COV_PRIOR, HAND_SET_NOISE_STD, observation_noise_var
from handover_sim.sim.task import Observation
from handover_sim.sim.human import HumanMotion


@pytest.fixture(scope="module")
def demos(seed2_demos):
    return seed2_demos


@pytest.fixture(scope="module")
def model(seed2_model):
    return seed2_model


@pytest.fixture(scope="module")
def calibrated(demos):
    """The default interaction model (noise and prior strength calibrated) on demos recorded with
    1 mm of wrist noise, as the LOOCV records them, the sensor's 1 mm as the wrist noise floor."""
    rng = np.random.default_rng(0)
    train = list(demos)[1:]
    xs = []
    for d in train:
        x = d.trajectory().copy()
        x[:, :3] += 0.001 * rng.standard_normal((x.shape[0], 3))
        xs.append(x)
    return fit_interaction_model(xs, demos.dt, cup_offsets=np.array([d.cup_place - d.place for d in train]),
                                 max_iter=3, noise_std=None, cov_prior=None, wrist_noise_floor=0.001)


def test_the_interaction_model_learns_its_observation_model(calibrated, model):
    p = calibrated.promp
    assert p.calibration_ is not None and p.noise_var is None and p.cov_prior is None
    # calibrated on wrist prefixes, scored on the robot DoFs (whose noise is chosen per DoF)
    assert p.calibration_["dims"] == [0, 1, 2] and p.calibration_["target_dims"] == list(range(3, 10))
    assert p.calibration_["profiled_dims"] == list(range(3, 10))
    assert np.all(p.predict_noise_var_[:3] >= 0.001 ** 2) and p.prior_strength_ is not None
    # the hand-set option is the model before calibration: fixed values, no calibration
    q = model.promp
    assert q.calibration_ is None and q.prior_strength_ is None
    np.testing.assert_array_equal(q.predict_noise_var_, observation_noise_var("joint", HAND_SET_NOISE_STD))
    assert q.cov_prior == HAND_SET_COV_PRIOR


def test_the_calibrated_model_declines_a_foreign_movement_and_takes_a_familiar_one(calibrated, demos):
    d = demos[0]  # held out of the training set
    foreign = HumanMotion(place=d.wrist[0] + [0.0, 1.4, 0.3], duration=3.0, start=d.wrist[0])
    pol = make_policy("online-paper", calibrated, rng=0)
    _drive(pol, foreign.wrist(np.arange(0, 3.0, d.dt)), d.q[0], d.dt)
    assert pol.declined
    pol = make_policy("online-paper", calibrated, rng=0)
    _drive(pol, d.wrist + 0.001 * np.random.default_rng(1).standard_normal(d.wrist.shape), d.q[0], d.dt)
    assert not pol.declined and pol.decision["log_evidence_per_coord"] > calibrated.evidence_threshold


def _obs(k, dt, wrist, q):
    return Observation(t=k * dt, step=k, wrist=wrist, q=q, qd=np.zeros(7), grasp_pos=np.zeros(3),
                       grasp_jac=np.zeros((3, 7)), fingers_on_cup=(False, False), cup_released=False)


def _drive(policy, wrist_path, q0, dt):
    policy.reset(q0=q0, dt=dt)
    cmds = []
    for k, w in enumerate(wrist_path):
        cmds.append(policy.act(_obs(k, dt, w, cmds[-1] if cmds else q0)).q_target)
    return np.array(cmds)


def test_window_length_counts_rows_to_the_distance():
    w = np.c_[np.linspace(0, 1, 11), np.zeros(11), np.zeros(11)]
    w[3] = np.nan
    assert window_length(w, 0.5) == 6  # row 5 is 0.5 m from row 0
    assert window_length(w, 2.0) is None


@pytest.mark.parametrize("name", ["online-paper", "online-continuous", "fixed-phase"])
def test_plan_starts_where_the_robot_is(model, demos, name):
    d = demos[0]
    pol = make_policy(name, model, rng=0)
    pol.reset(q0=d.q[0], dt=d.dt)
    q_prev, k = d.q[0], 0
    while pol.plan_ is None:
        q_prev = pol.act(_obs(k, d.dt, d.wrist[k], q_prev)).q_target
        k += 1
    # at the step the first plan was made the command moved by the plan's own step, not by the
    # offset between home and the plan at that time (~0.1 rad here)
    j = k - 1
    plan_step = np.abs(pol.plan_.mean[j + 1, 3:10] - pol.plan_.mean[j, 3:10]).max()
    offset = np.abs(pol.blend.offset_).max()
    assert np.abs(q_prev - d.q[0]).max() <= plan_step + 1e-3
    assert offset > 10 * (plan_step + 1e-3)  # the test would see a jump if there were one


def test_a_foreign_movement_is_declined(model, demos):
    # the person walks sideways instead of toward the robot: no learned phase explains it
    d = demos[0]
    foreign = HumanMotion(place=d.wrist[0] + [0.0, 1.4, 0.3], duration=3.0, start=d.wrist[0])
    path = foreign.wrist(np.arange(0, 3.0, d.dt))
    pol = make_policy("online-paper", model, rng=0)
    cmds = _drive(pol, path, d.q[0], d.dt)
    assert pol.declined
    np.testing.assert_array_equal(cmds, np.repeat(d.q[0][None], len(cmds), 0))


def test_a_familiar_movement_is_not_declined(model, demos):
    d = demos[0]  # held out of the training set
    pol = make_policy("online-paper", model, rng=0)
    _drive(pol, d.wrist, d.q[0], d.dt)
    assert not pol.declined and pol.plan_ is not None
    assert pol.decision["log_evidence_per_coord"] > model.evidence_threshold


def test_bad_names_and_inputs(model):
    with pytest.raises(UnknownNameError, match="online-paper"):
        make_policy("online", model)
    with pytest.raises(InvalidInputError, match="alpha_true"):
        make_policy("time-aligned", model)
    with pytest.raises(InvalidInputError, match=r"\(T, 10\)"):
        fit_interaction_model([np.zeros((10, 3))] * 3, 0.01, cup_offsets=np.zeros((3, 3)))


def test_occlusion_does_not_dilute_the_evidence(model, demos):
    # 30 % of the observation window hidden: the evidence per observed coordinate stays the same
    # kind of number as without occlusion, so a familiar movement is still accepted
    d = demos[0]
    m = window_length(d.wrist, 0.5)
    occluded = d.wrist.copy()
    occluded[int(0.35 * m): int(0.65 * m)] = np.nan
    pol = make_policy("online-paper", model, rng=0)
    _drive(pol, occluded, d.q[0], d.dt)
    assert not pol.declined
    assert pol.decision["log_evidence_per_coord"] > model.evidence_threshold


def _obs_at(q, grasp, J, touching=False, R_now=None, Jr=None):
    return Observation(t=0.0, step=0, wrist=np.array([1.0, 0.0, 1.1]), q=q, qd=np.zeros(7),
                       grasp_pos=grasp, grasp_jac=J, fingers_on_cup=(touching, False), cup_released=False,
                       grasp_rot=R_now, grasp_jac_rot=Jr)


def _ctx(obs, *, z=1.0, q_plan=None, q_corr=None, cup=None, cup_ahead=None, cup_box=None,
         grasp_rotation=None, dt=0.01):
    q = np.asarray(obs.q, dtype=float)
    return CorrectionContext(obs=obs, z=z, q_plan=q if q_plan is None else q_plan, q_last=q,
                             q_corr=np.zeros(7) if q_corr is None else q_corr, dt=dt, cup=cup,
                             cup_ahead=cup_ahead, cup_box=cup_box, grasp_rotation=grasp_rotation)


def _servo(**kw):
    return GraspServo(joint_range=arm_joint_range(), **kw)


CUP = np.array([0.9, 0.0, 1.1])


def test_terminal_correction_moves_toward_the_cup_and_backs_off_on_touch():
    rng = np.random.default_rng(0)
    J = rng.standard_normal((3, 7)) * 0.3
    q0 = np.zeros(7)
    grasp = CUP + np.array([-0.1, 0.0, 0.0])  # straight behind the cup: no lateral error
    part = TerminalCorrection(servo=_servo())
    part.reset()
    q_corr = part.step(_ctx(_obs_at(q0, grasp, J), cup=CUP))
    step = J @ q_corr
    # one control step toward the cup, at most speed * dt (DLS damping shortens it a bit)
    assert step[0] > 0 and np.linalg.norm(step) <= part.speed * 0.01 + 1e-9
    assert part.start_error_ == pytest.approx(0.1)
    assert part.step(_ctx(_obs_at(q0, grasp, J), z=0.5, cup=CUP)) is None  # before its phase
    reflex = TouchReflex(servo=_servo())
    assert reflex.step(_ctx(_obs_at(q0, grasp, J), cup=CUP)) is None  # no touch: does not act
    q_plan = q0 + 0.01  # the plan has moved on since the last command (q0)
    q_cmd = q_plan + reflex.step(_ctx(_obs_at(q0, grasp, J, touching=True), q_plan=q_plan, cup=CUP))
    # an open finger on the cup: the command leaves the plan and backs off along -x from the last
    # command, within the speed limit
    assert (J @ (q_cmd - q0))[0] < 0
    assert np.linalg.norm(J @ (q_cmd - q0)) <= reflex.speed * 0.01 + 1e-9


def _rot(axis, angle):
    a = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


@pytest.mark.parametrize("angle", [0.0, 1e-8, 0.3, 2.0, np.pi - 1e-6, np.pi])
def test_so3_log_inverts_axis_angle(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    v = so3_log(_rot(axis, angle))
    if angle == np.pi:  # a half turn: the axis up to its sign
        assert abs(abs(v @ axis) - np.pi) < 1e-6
    else:
        assert np.allclose(v, angle * axis, atol=1e-6)


def test_terminal_correction_turns_the_gripper_toward_the_learned_orientation():
    rng = np.random.default_rng(1)
    J = rng.standard_normal((3, 7)) * 0.3
    Jr = rng.standard_normal((3, 7))
    q0 = np.zeros(7)
    R_goal = _rot([0, 1, 0], 0.4)
    R_now = _rot([1, 0, 0], 0.3) @ R_goal  # 0.3 rad off about x
    obs = _obs_at(q0, CUP, J, R_now=R_now, Jr=Jr)
    part = TerminalCorrection(servo=_servo())
    part.reset()
    w = Jr @ part.step(_ctx(obs, cup=CUP, grasp_rotation=R_goal))  # the rotation the step makes
    assert w[0] < 0 and np.linalg.norm(w) <= part.servo.angular_speed * 0.01 + 1e-9
    # without hold_orientation, the same observation asks for no motion (the grasp is at the cup)
    part = TerminalCorrection(servo=_servo(hold_orientation=False))
    part.reset()
    assert np.linalg.norm(part.step(_ctx(obs, cup=CUP, grasp_rotation=R_goal))) < 1e-12


def test_terminal_correction_leaves_joints_at_their_limits_alone():
    J = np.zeros((3, 7))
    J[0, 3] = 1.0  # only joint 4 moves the grasp site in x ...
    J[0, 1] = 0.5  # ... and joint 2 does too
    q0 = np.zeros(7)
    q0[3] = arm_joint_range()[3, 1] - 0.02  # joint 4 within 0.05 rad of its upper limit
    part = TerminalCorrection(servo=_servo())
    part.reset()
    q_corr = part.step(_ctx(_obs_at(q0, CUP - [0.1, 0, 0], J), cup=CUP))
    assert q_corr[3] == 0.0 and q_corr[1] > 0


def test_joint_ranges_come_from_the_robot_model():
    r = arm_joint_range()
    assert r.shape == (7, 2) and np.all(r[:, 0] < 0) and np.all(r[:, 1] > 0)
    from handover_sim.sim.scene import HandoverScene

    np.testing.assert_array_equal(r, HandoverScene().joint_range)


def test_continuous_mode_resamples_its_phases_around_the_posterior(model, demos):
    """demos[0] is held out of the model (a 10-demo set, so its speed may lie outside the
    others'); with resampling the phase samples gather round the posterior, without it they stay
    the prior's draws."""
    d = demos[0]
    a_true = 1.0 / d.duration
    got = {}
    for refine in (4, 0):
        pol = make_policy("online-continuous", model, rng=0, refine=refine)
        _drive(pol, d.wrist, d.q[0], d.dt)
        a = pol.phase.phase_samples[:, 0]
        got[refine] = (pol.phase.n_resamples, float(np.std(a)), abs(pol.decision["alpha_mean"] / a_true - 1))
    assert got[0][0] == 0 and got[4][0] >= 10  # every 10 steps over a movement of >= 2 s
    assert got[4][1] < 0.2 * got[0][1]  # the samples concentrate (prior std vs posterior spread)
    assert got[4][2] < 0.05  # the 5 % at 50 cm


def test_early_alignment_moves_across_the_approach_axis_only():
    rng = np.random.default_rng(2)
    J = rng.standard_normal((3, 7)) * 0.3
    q0 = np.zeros(7)
    part = EarlyAlignment(servo=_servo(hold_orientation=False), start_phase=0.6, end_phase=0.85)
    part.reset()
    obs = _obs_at(q0, np.zeros(3), J)
    assert np.all(part.step(_ctx(obs, z=0.7)) == 0.0)  # no predicted place yet: nothing to align to
    assert part.step(_ctx(obs, z=0.9, cup_ahead=CUP)) is None  # past its phase: the terminal part's
    assert part.step(_ctx(obs, z=0.5, cup_ahead=CUP)) is None
    grasp = CUP + np.array([-0.3, -0.05, 0.02])  # 30 cm short, 5 cm to the side, 2 cm high
    step = J @ part.step(_ctx(_obs_at(q0, grasp, J), z=0.7, cup_ahead=CUP))
    lateral = np.array([0.0, 0.05, -0.02])
    assert abs(step[0]) < 0.05 * np.linalg.norm(step)  # (DLS damping leaves a trace along x)
    assert step @ lateral > 0.95 * np.linalg.norm(step) * np.linalg.norm(lateral)


def test_a_cup_out_of_reach_is_not_chased():
    """A person who stopped on the way: the terminal correction does not reach for the cup; the
    waiting part backs ``back`` behind where the plan put the gripper, and no further."""
    rng = np.random.default_rng(3)
    J = rng.standard_normal((3, 7)) * 0.3
    q0 = np.zeros(7)
    servo = _servo(hold_orientation=False)
    terminal, wait = TerminalCorrection(servo=servo), Waiting(servo=servo)
    terminal.reset()
    wait.reset()
    far = np.column_stack([CUP + 0.5, CUP + 0.6])  # the cup is not inside
    obs = _obs_at(q0, CUP - np.array([0.3, 0.0, 0.0]), J)
    assert terminal.step(_ctx(obs, cup=CUP, cup_box=far)) is None
    q_corr, moved = np.zeros(7), []
    for _ in range(100):
        new = wait.step(_ctx(obs, cup=CUP, cup_box=far, q_corr=q_corr))
        moved.append(J @ (new - q_corr))
        q_corr = new
    total = np.sum(moved, axis=0)
    assert total[0] < 0  # backed off along -x, away from the person ...
    assert abs(np.linalg.norm(total) - wait.back) < 0.1 * wait.back  # ... 6 cm, then waits
    assert np.linalg.norm(moved[-1]) < 1e-12
    near = np.column_stack([CUP - 0.1, CUP + 0.1])  # in reach now
    assert wait.step(_ctx(obs, cup=CUP, cup_box=near, q_corr=q_corr)) is None
    assert (J @ (terminal.step(_ctx(obs, cup=CUP, cup_box=near, q_corr=q_corr)) - q_corr))[0] > 0


def test_gripper_rule_and_in_box():
    rule = GripperRule(close_phase=0.99, close_tol=0.02)
    assert not rule.ready(0.98, CUP, CUP)  # too early
    assert not rule.ready(1.0, CUP + [0.03, 0, 0], CUP) and not rule.ready(1.0, CUP, None)
    assert rule.ready(1.0, CUP + [0.01, 0, 0], CUP)
    box = np.column_stack([CUP - 0.1, CUP + 0.1])
    assert in_box(CUP, box) and not in_box(CUP + 0.2, box) and in_box(CUP + 5, None)


def test_plan_blend_fades_the_start_offset_out():
    blend = PlanBlend(min_blend=0.5, blend_fraction=0.8, replan_tau=0.2)
    blend.start(t=1.0, duration=3.0, offset=np.ones(7), replan=False)
    assert blend.weight(1.0) == 1.0 and blend.weight(1.0 + 0.8 * 2.0) == 0.0
    assert 0.0 < blend.weight(1.5) < 1.0
    blend.start(t=1.0, duration=3.0, offset=np.ones(7), replan=True)
    assert blend.weight(1.2) == pytest.approx(np.exp(-1.0))


def test_a_wrong_phase_estimator_is_refused(model):
    with pytest.raises(InvalidInputError, match="PhaseEstimator"):
        HandoverPolicy(model, object())


def test_continuous_replans_compute_two_rows_and_full_plan_the_rest(model, demos):
    d = demos[0]
    pol = make_policy("online-continuous", model, rng=0)
    pol.reset(q0=d.q[0], dt=d.dt)
    q_prev, checked = d.q[0], False
    for k, w in enumerate(d.wrist):
        q_prev = pol.act(_obs(k, d.dt, w, q_prev)).q_target
        if not checked and pol.decision is not None and pol.plan_ is not pol.decision["prediction"]:
            part = pol.plan_.mean[:, 3:10]
            assert np.all(np.isfinite(part[k:k + 2])) and not np.all(np.isfinite(part))
            full = pol.full_plan().mean[:, 3:10]
            assert np.all(np.isfinite(full))
            assert np.allclose(full[k:k + 2], part[k:k + 2], atol=1e-9)  # the same posterior
            checked = True
    assert checked
    # the movement is over: the plan kept from here on has all its rows
    assert pol.phase.frozen and np.all(np.isfinite(pol.plan_.mean[:, 3:10]))


def test_continuous_mode_does_not_start_on_sensor_noise(model, demos):
    """A person standing still, seen with 1 cm noise: single rows jump 3 cm apart now and then
    (|difference of two rows| > 3 cm has probability ~17 % per row pair at 1 cm per axis), the
    10-row means do not (their difference has a std of 0.45 cm per axis)."""
    d = demos[0]
    rng = np.random.default_rng(4)
    still = d.wrist[0] + 0.01 * rng.standard_normal((150, 3))
    pol = make_policy("online-continuous", model, rng=0)
    cmds = _drive(pol, still, d.q[0], d.dt)
    # not started at all: no plan, and no evidence check that could decline on a few noisy rows
    assert pol.plan_ is None and not pol.declined and pol.phase.online_.n_observed == 150
    assert np.array_equal(cmds, np.repeat(d.q[0][None], len(cmds), 0))
    moving = d.wrist + 0.001 * rng.standard_normal(d.wrist.shape)
    pol = make_policy("online-continuous", model, rng=0)
    _drive(pol, moving, d.q[0], d.dt)
    assert pol.plan_ is not None and not pol.declined
