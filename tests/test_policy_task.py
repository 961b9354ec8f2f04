"""The task representation: names, SO(3) maps, the arm's kinematics, the executions, the learned
grasp pose, the closed loop without the corrections, K-fold grouping and the CLI flags."""

import inspect
import warnings

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments.handover import LoocvConfig, fold_setup, run_fold, run_loocv
from handover_sim.experiments.handover.config import fold_group
from handover_sim.geometry import so3_exp, so3_log
from handover_sim.policy import (
    REPRESENTATIONS,
    JointExecution,
    TaskExecution,
    check_representation,
    fit_interaction_model,
    make_policy,
    observation_noise_var,
)
from handover_sim.sim.ik import ArmKinematics
from handover_sim.sim.scene import HandoverScene


def test_an_unknown_representation_is_a_named_error_listing_the_valid_ones():
    for call in (lambda: check_representation("cartesian"),
                 lambda: LoocvConfig(representation="cartesian"),
                 lambda: fit_interaction_model([np.zeros((5, 10))], 0.01, cup_offsets=np.zeros((1, 3)),
                                               representation="cartesian")):
        with pytest.raises(UnknownNameError) as e:
            call()
        for name in REPRESENTATIONS:
            assert name in str(e.value)


def test_the_cli_reports_an_unknown_representation(capsys):
    from handover_sim.cli import main

    assert main(["loocv", "--representation", "cartesian", "--out", "unused"]) == 2
    assert "joint, task" in capsys.readouterr().err


def test_so3_exp_inverts_so3_log():
    rng = np.random.default_rng(0)
    for _ in range(50):
        w = rng.normal(size=3)
        w *= rng.uniform(0, 3.0) / np.linalg.norm(w)
        R = so3_exp(w)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(so3_log(R), w, atol=1e-9)


def test_the_arm_kinematics_match_the_scene_and_finite_differences():
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    q = np.array([0.1, 0.6, -0.2, -1.4, 0.3, 0.5, -0.1])
    p, R, J = kin.pose_jacobian(q)
    p_s, R_s = scene.site_pose_at(q)
    np.testing.assert_allclose(p, p_s, atol=1e-12)
    np.testing.assert_allclose(R, R_s, atol=1e-12)
    h = 1e-6  # forward differences: error ~ h * curvature (< 1e-5 for an arm of ~1 m)
    for j in range(7):
        dq = np.zeros(7)
        dq[j] = h
        p1, R1 = kin.pose(q + dq)
        np.testing.assert_allclose((p1 - p) / h, J[:3, j], atol=1e-5)
        np.testing.assert_allclose(so3_log(R1 @ R.T) / h, J[3:, j], atol=1e-5)


def test_the_pose_dofs_reuse_the_wrist_and_joint_noise():
    v = observation_noise_var("task", (0.003, 0.002))
    np.testing.assert_allclose(v, [0.003 ** 2] * 3 + [0.002 ** 2] * 7 + [0.003 ** 2] * 3 + [0.002 ** 2] * 3)
    assert observation_noise_var("joint", (0.003, 0.002)).shape == (10,)
    assert observation_noise_var("task", None) is None


@pytest.fixture(scope="module")
def demos():
    from handover_sim.demos import make_demos

    return make_demos(n=10, seed=5, progress=False)


@pytest.fixture(scope="module")
def task_fold(demos):
    return fold_setup(demos, 0, LoocvConfig(representation="task"))


def test_the_joint_execution_commands_the_predicted_joints_plus_the_faded_offset():
    ex = JointExecution()
    ex.reset(None, joint_range=np.tile([-3.0, 3.0], (7, 1)))
    row = np.arange(10, dtype=float) / 10
    q_from = np.full(7, 0.5)
    off = ex.start(row, q_from)
    np.testing.assert_allclose(ex.command(row, 1.0, q_from), q_from)  # the plan starts where the robot is
    np.testing.assert_allclose(ex.command(row, 0.0, q_from), row[3:10])
    np.testing.assert_allclose(ex.command(row, 0.25, q_from), row[3:10] + 0.25 * off)
    assert all(v is None for v in ex.metrics.values())


def test_the_task_execution_follows_a_reachable_pose_and_counts_an_unreachable_one(task_fold):
    _, test, model, _, _ = task_fold
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    ex = TaskExecution(kinematics=kin)
    ex.reset(model, joint_range=scene.joint_range)
    q0 = test.q[-1]
    p0, R0 = kin.pose(q0)
    row = np.zeros(16)
    row[3:10] = q0
    row[10:13] = p0
    row[13:16] = so3_log(R0 @ model.grasp_rotation.T)
    ex.start(row, q0)
    # 2 cm away along x: two Gauss-Newton steps of a smooth map land within a fraction of a mm
    near = row.copy()
    near[10] += 0.02
    q = ex.command(near, 0.0, q0)
    assert np.linalg.norm(kin.pose(q)[0] - near[10:13]) < 5e-4
    assert ex.metrics["ik_lag_steps"] == 0
    # 2 m away: out of reach; the step is counted, not hidden, and the joints stay in range
    far = row.copy()
    far[10] += 2.0
    q = ex.command(far, 0.0, q0)
    m = ex.metrics
    assert m["ik_lag_steps"] == 1 and m["ik_max_residual"] > 1.0
    assert np.all(q >= scene.joint_range[:, 0]) and np.all(q <= scene.joint_range[:, 1])


def test_the_task_execution_needs_a_task_model(demos):
    _, _, joint_model, _, _ = fold_setup(demos, 0, LoocvConfig(representation="joint"))
    pol = make_policy("online-continuous", joint_model)
    assert isinstance(pol.execution, JointExecution)
    with pytest.raises(InvalidInputError):
        TaskExecution().reset(joint_model, joint_range=np.tile([-3.0, 3.0], (7, 1)))


def test_the_learned_grasp_pose_follows_the_wrist_rigidly(demos):
    # Conditioned on a held-out demo's whole wrist path at its true phase, the predicted grasp
    # position at the handover must land near the taught one. The map is close to rigid, so 9
    # training demos give millimetres; 1 cm is the gripper's tolerance (the closing gate's 2 cm
    # halved), which the joint representation misses on this set. The observation model is the
    # hand-set one: the property is the representation's; the calibrated model of 9 demos trusts
    # the wrist less (its chosen wrist noise is 0.5-6 cm) and misses 1 cm on fold 3 (1.4 cm)
    cfg = LoocvConfig(representation="task", observation_model="hand-set")
    kin = ArmKinematics(HandoverScene())
    errs = []
    for fold in (0, 3, 7):
        _, test, model, motion, _ = fold_setup(demos, fold, cfg)
        pred = model.promp.predict(test.trajectory()[:, :3], test.dt, dims=[0, 1, 2],
                                   alpha=1.0 / motion.t_end, return_var=False)
        errs.append(np.linalg.norm(pred.mean[-1, 10:13] - kin.pose(test.q[-1])[0]))
    assert max(errs) < 0.01, errs


CONTINUOUS_TASK = LoocvConfig(representation="task", methods=("online-continuous",))


@pytest.fixture(scope="module")
def continuous_task_folds(demos):
    return {fold: run_fold(demos, fold, CONTINUOUS_TASK).records[0] for fold in (2, 6)}


def test_the_continuous_task_policy_takes_the_cup_without_the_corrections(continuous_task_folds):
    # the ProMP alone (no terminal correction, alignment, reflex or waiting), closed loop in physics
    assert CONTINUOUS_TASK.terminal_correction is False
    for fold, rec in continuous_task_folds.items():
        assert rec["outcome"] == "success", (fold, rec["outcome"], rec["detail"])
        # the differential IK followed the predicted pose at every step (to 5 mm)
        assert rec["ik_lag_steps"] == 0 and rec["ik_max_residual"] < 0.005
        assert rec["correction_start_distance"] is None  # no correction ran


@pytest.mark.slow
def test_a_task_fold_is_the_same_in_a_worker_process(demos, continuous_task_folds, tmp_path):
    path = tmp_path / "demos.npz"
    demos.save(path)
    b = run_loocv(path, CONTINUOUS_TASK, folds=[2, 6], workers=2, progress=False)["folds"]
    assert b == [continuous_task_folds[2], continuous_task_folds[6]]  # every float, bit for bit


def test_k_fold_groups_consecutive_demos_and_loocv_holds_out_one():
    loo, k10 = LoocvConfig(), LoocvConfig(n_folds=10)
    assert [fold_group(loo, 22, i) for i in range(22)] == list(range(22))
    g = [fold_group(k10, 100, i) for i in range(100)]
    assert g == sorted(g) and set(g) == set(range(10)) and all(g.count(x) == 10 for x in range(10))
    with pytest.raises(InvalidInputError):
        LoocvConfig(n_folds=1)


def test_cli_flags_reach_the_config():
    from handover_sim.cli import build_parser
    from handover_sim.experiments.handover.loocv import run_loocv_cli

    a = build_parser().parse_args(["loocv", "--representation", "joint", "--terminal-correction",
                                   "--n-demos", "50"])
    assert a.representation == "joint" and a.terminal_correction is True and a.n_demos == 50
    a = build_parser().parse_args(["loocv"])
    assert a.representation == "task" and a.terminal_correction is False
    a = build_parser().parse_args(["run"])
    assert a.representation == "task" and a.baseline == "joint" and a.terminal_correction is False
    assert LoocvConfig().terminal_correction is False  # the primary results: the ProMP alone
    # the library's defaults are the CLI's: a LoocvConfig() or run_loocv_cli() runs what
    # `handover-sim loocv` runs (the joint default of the config was a trap: scripts built on it
    # evaluated the baseline)
    assert LoocvConfig().representation == build_parser().parse_args(["loocv"]).representation == "task"
    assert inspect.signature(run_loocv_cli).parameters["representation"].default == "task"
    assert inspect.signature(run_loocv).parameters["config"].default == LoocvConfig()
    assert build_parser().parse_args(["loocv"]).observation_model == "calibrated" == LoocvConfig().observation_model
    a = build_parser().parse_args(["loocv", "--observation-model", "hand-set"])
    assert a.observation_model == "hand-set"
    with pytest.raises(UnknownNameError, match="hand-set"):
        LoocvConfig(observation_model="learned")


def test_the_hand_set_observation_model_takes_the_configured_values():
    from handover_sim.experiments.handover.folds import _observation_model

    cfg = LoocvConfig(observation_model="hand-set", model_wrist_noise=0.002, model_cov_prior=1e-6)
    assert _observation_model(cfg) == {"noise_std": (0.002, 0.003), "cov_prior": 1e-6}
    assert _observation_model(LoocvConfig())["noise_std"] is None  # calibrated: nothing fixed
    for bad in (-1.0, float("nan"), "1e-3"):
        with pytest.raises(InvalidInputError, match="model_cov_prior"):
            LoocvConfig(model_cov_prior=bad)


def test_the_calibration_prefixes_span_the_decision_point_to_the_final_approach():
    from handover_sim.policy.model import LAST_PREFIX, calibration_fractions

    # a wrist moving 1 m in a straight line over 101 rows: 0.5 m of motion is half the demo
    x = np.zeros((101, 10))
    x[:, 0] = np.linspace(0.0, 1.0, 101)
    (fr,) = calibration_fractions([x], 0.5, n=3)
    assert len(fr) == 3 and fr[-1] == pytest.approx(LAST_PREFIX)
    assert 0.45 < fr[0] < 0.55 and fr[1] == pytest.approx(0.5 * (fr[0] + LAST_PREFIX))
    # a decision point later than the last prefix: that prefix only
    (late,) = calibration_fractions([x], 0.99, n=3)
    assert len(late) == 1 and late[0] > LAST_PREFIX
    with pytest.raises(InvalidInputError, match="n must be"):
        calibration_fractions([x], 0.5, n=1)


@pytest.mark.slow
def test_the_calibrated_model_trusts_the_wrist_where_the_gripper_closes():
    # Seed-3 set, fold 18: the calibration that scored whole remaining approaches by their summed
    # squared error chose a wrist noise of 72-115 mm there: the grasp predicted from the whole wrist
    # path landed 1.3 cm from the taught one at the true phase (2.1 cm at the estimated phase, past
    # the closing gate's 2 cm), and the fold timed out; both checks below fail on that version.
    # Scored per prefix up to the final approach, the wrist noise must stay near the sensor's 1 mm
    # (a few mm: the hand-set value was 3 mm) and the grasp within the gripper's 1 cm.
    from handover_sim.demos import make_demos

    demos = make_demos(n=22, seed=3, progress=False)
    cfg = LoocvConfig(representation="task", seed=3)
    _, test, model, motion, _ = fold_setup(demos, 18, cfg)
    wrist_sd = np.sqrt(model.promp.predict_noise_var_[:3])
    assert np.all(wrist_sd < 0.005), wrist_sd
    pred = model.promp.predict(test.trajectory()[:, :3], test.dt, dims=[0, 1, 2], alpha=1.0 / motion.t_end,
                               return_var=False)
    err = np.linalg.norm(pred.mean[-1, 10:13] - ArmKinematics(HandoverScene()).pose(test.q[-1])[0])
    assert err < 0.01, err


def test_kappa_at_the_floor_of_the_handover_climb_is_not_an_edge():
    # Seed-0 set, fold 3: the climb sweeps kappa down to its lowest decade at one wrist noise and
    # then moves the noise; the criterion has converged toward kappa -> 0 on the profile it ran,
    # so the choice is the limit of no prior, not an edge of the search (this fit warned "prior
    # strength kappa = 1e-6 (range 1e-6..1e+2)" when only a profile at the final noise counted).
    from handover_sim.demos import make_demos
    from handover_sim.promp.calibrate import CalibrationWarning

    demos = make_demos(n=22, seed=0, progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", CalibrationWarning)
        _, _, model, _, _ = fold_setup(demos, 3, LoocvConfig(representation="task", seed=0))
    c = model.promp.calibration_
    assert model.promp.prior_strength_ < 1e-6 and c["kappa_at_floor"] and not c["edge"]
