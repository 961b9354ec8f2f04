"""The continuous mode with the phase tracker ("online-tracker"): holding through a pause, outlier
rows, the speed_change condition, and a closed-loop fold under a pause."""

import numpy as np
import pytest

from handover_sim.errors import InvalidInputError, PhaseModelError, UnknownNameError
from handover_sim.experiments.handover import LoocvConfig, run_fold
from handover_sim.experiments.handover.folds import test_motion
from handover_sim.policy import POLICY_NAMES, Tracking, make_policy
from handover_sim.promp.track import PhaseTracker
from handover_sim.sim.human import HumanMotion, observe
from handover_sim.sim.task import Observation


@pytest.fixture(scope="module")
def demos(seed2_demos):
    return seed2_demos


@pytest.fixture(scope="module")
def model(seed2_model):
    return seed2_model


def _obs(k, dt, wrist, q):
    return Observation(t=k * dt, step=k, wrist=wrist, q=q, qd=np.zeros(7), grasp_pos=np.zeros(3),
                       grasp_jac=np.zeros((3, 7)), fingers_on_cup=(False, False), cup_released=False)


def _drive(policy, wrist_rows, q0, dt):
    policy.reset(q0=q0, dt=dt)
    cmds = []
    for k, w in enumerate(wrist_rows):
        cmds.append(policy.act(_obs(k, dt, w, cmds[-1] if cmds else q0)).q_target)
    return np.array(cmds)


def _paused(demo, pause_s=1.0):
    d = dict(demo.motion)
    d["pause_at"], d["pause_s"] = 0.5, pause_s
    return HumanMotion(**d)


def test_the_tracker_policy_is_registered():
    assert "online-tracker" in POLICY_NAMES
    with pytest.raises(UnknownNameError, match="online-tracker"):
        LoocvConfig(methods=("online-trackr",))


@pytest.mark.parametrize("kwargs", [dict(n_particles=1), dict(n_particles=1.5), dict(process_noise=-0.1),
                                    dict(stop_rate=float("nan")), dict(resume_rate=-1.0),
                                    dict(resample_below=1.5), dict(warp_until=1.2), dict(warp_window=0.0),
                                    dict(max_warp=-1.0), dict(change_evidence=0.0), dict(change_evidence=-5.0),
                                    dict(change_evidence=float("nan")), dict(change_evidence="10"),
                                    dict(change_evidence=True)])
def test_bad_settings_are_named_errors_when_the_policy_is_made(kwargs):
    with pytest.raises(InvalidInputError):
        Tracking(**kwargs)


def test_an_unknown_speed_warp_lists_the_valid_ones():
    with pytest.raises(UnknownNameError, match="phase"):
        Tracking(speed_warp="speed")
    assert Tracking(speed_warp=True).speed_warp == "ratio" and Tracking(speed_warp=False).speed_warp == "off"
    assert Tracking().speed_warp == "detect" and Tracking().proposal_start


def test_an_unknown_phase_source_lists_the_valid_ones():
    with pytest.raises(UnknownNameError, match="clock"):
        Tracking(phase_source="particle")


@pytest.mark.filterwarnings("ignore:invalid value encountered:RuntimeWarning")  # inf * 0 in the phase grid
def test_a_phase_model_that_cannot_be_integrated_is_a_named_error(model):
    import copy

    bad = copy.deepcopy(model)
    bad.promp.mu_alpha_ = np.array([np.inf])
    pol = make_policy("online-tracker", bad, rng=0, terminal_correction=False)
    with pytest.raises(PhaseModelError, match="integrated"):
        pol.reset(q0=np.zeros(7), dt=model.dt)


@pytest.mark.parametrize("source, proposal_start", [("clock", True), ("clock", False), ("particles", True)])
def test_the_phase_and_the_robot_hold_during_a_pause_and_resume_after(model, demos, source, proposal_start):
    d = demos[0]  # held out of the training set
    motion = _paused(d)
    t = motion.times(d.dt)
    rows = observe(motion.wrist(t), 0, noise_std=0.001)
    pol = make_policy("online-tracker", model, rng=0, terminal_correction=False)
    pol.phase.phase_source = source
    pol.phase.proposal_start = proposal_start
    cmds = _drive(pol, rows, d.q[0], d.dt)
    log = pol.phase.track_log  # t, z mean, z sd, p(stopped), zdot mean
    z_true = motion.phase(t)
    still = np.flatnonzero(np.abs(np.diff(z_true, prepend=-1.0)) < 1e-12)
    plateau = still[(t[still] > 0.2) & (t[still] < motion.t_end - 0.2)]  # the pause, not the end
    # the tracker needs a few rows of a still wrist to tell a stop from a slow phase: judge the
    # pause from 0.3 s after the wrist stood still on
    held = plateau[t[plateau] >= t[plateau[0]] + 0.3]
    assert held.size > 40
    assert np.all(log[held, 3] > 0.5)  # p(stopped)
    assert np.ptp(log[held, 1]) < 0.01  # the phase estimate stands still
    # the robot stands still too: while the tracker holds, the policy repeats its last command
    k0, k1 = held[0], held[-1]
    assert np.ptp(cmds[k0:k1 + 1], axis=0).max() == 0.0
    # over the same time of the unpaused reach it moves (the test would see an advance)
    plain = HumanMotion(**d.motion)
    pol_plain = make_policy("online-tracker", model, rng=0, terminal_correction=False)
    pol_plain.phase.phase_source = source
    pol_plain.phase.proposal_start = proposal_start
    unpaused = _drive(pol_plain, observe(plain.wrist(plain.times(d.dt)), 0, noise_std=0.001), d.q[0], d.dt)
    assert np.abs(unpaused[k1] - unpaused[k0]).max() > 0.05
    assert np.abs(cmds[-1] - cmds[k1]).max() > 0.05  # the robot resumes after the pause
    # and both resume: the phase runs on after the pause, and the robot's plan reaches the
    # handover (z = 1; at the end of the reach the person stands at the handover place and the
    # robot finishes its reach from the tracked phase)
    assert log[-1, 1] > log[held, 1].max() + 0.1
    # the particles' phase may stand still short of 1 at the end of the reach; the tracker
    # restarted from the clock's proposal (the default) sees a second, false stop after the
    # resume on this 9-demo set (true phase 0.53-0.82, 0.3 s), the robot waits and its plan is
    # at 0.94 when these rows end
    if source == "clock" and not proposal_start:
        assert np.nanmax(pol.plan_.z_mean) >= 0.99
    assert np.all(np.isfinite(cmds))


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")  # the absurd rows' norms
@pytest.mark.parametrize("source", ["clock", "particles"])
def test_outlier_rows_hold_the_command_and_never_make_it_nan(model, demos, source):
    d = demos[0]
    motion = HumanMotion(**d.motion)
    rows = observe(motion.wrist(motion.times(d.dt)), 1, noise_std=0.001)
    k_bad = rows.shape[0] // 2
    rows[k_bad:k_bad + 5] = 1e160  # far beyond any particle's predictive density: -inf likelihood
    pol = make_policy("online-tracker", model, rng=0, terminal_correction=False)
    pol.phase.phase_source = source
    cmds = _drive(pol, rows, d.q[0], d.dt)
    assert np.all(np.isfinite(cmds))
    assert pol.phase.n_outliers_ == 5
    # the rows are not absorbed; the phase goes on by the motion model alone, without a jump
    z = pol.phase.track_log[k_bad - 1:k_bad + 6, 1]
    assert np.all(np.isfinite(z)) and np.all(np.abs(np.diff(z)) < 0.01)
    # held: the commands across the outlier rows move by no more than the plan's own last step
    step = np.abs(cmds[k_bad - 1] - cmds[k_bad - 2]).max()
    assert np.abs(cmds[k_bad + 4] - cmds[k_bad - 1]).max() <= 5 * step + 1e-9


def test_predict_at_equals_predict_when_all_particles_share_the_phase(model, demos):
    tr = PhaseTracker(model.promp, dims=(0, 1, 2), n_particles=8, rng=0)
    tr.update(demos[0].wrist[0])  # the first row: every particle is at z = 0
    a = tr.predict([0], return_var=False).mean
    b = tr.predict_at([0.0])
    np.testing.assert_allclose(b, a, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("fold", [0, 1])
def test_speed_change_motion_really_changes_speed(demos, fold):
    d = demos[fold]
    durations = np.array([x.duration for x in demos])
    motion, occlusion = test_motion(d, "speed_change", durations, fold)
    nominal, _ = test_motion(d, "nominal", durations, fold)
    assert occlusion is None
    assert motion.t_end == pytest.approx(nominal.t_end)  # same duration, same path ends
    np.testing.assert_allclose(motion.wrist([motion.t_end])[0], nominal.wrist([nominal.t_end])[0])
    half = motion.t_end / 2
    z_half = float(motion.phase([half])[0])
    first, second = z_half / half, (1.0 - z_half) / half  # mean phase rate per half, 1/s
    ratio = first / second if fold % 2 == 0 else second / first
    assert 1.5 <= ratio <= 2.0  # the second half 1.5-2x slower (even folds) or faster (odd)
    # and the nominal one does not change speed
    zn = float(nominal.phase([half])[0])
    assert zn == pytest.approx(0.5)


@pytest.mark.slow
def test_closed_loop_fold_under_a_pause_takes_the_cup_without_contact(seed0_demos12):
    order = np.argsort([x.duration for x in seed0_demos12], kind="stable")
    fold = int(order[len(order) // 2])  # a median-speed fold
    # the configuration the tracker's stress figures are reported with (README): the task
    # representation, the ProMP alone (no correction toward the observed cup)
    cfg = LoocvConfig(methods=("online-tracker",), condition="pause", representation="task",
                      terminal_correction=False)
    rec = run_fold(seed0_demos12, fold, cfg).records[0]
    assert rec["outcome"] == "success", rec  # not "human_contact", "dropped" or a timeout


def _phase_error_after_change(model, demos, fold, **settings):
    """RMS of the clock's phase against the true one after the speed change of fold ``fold``'s
    speed_change motion (true phase 0.6-0.95), the tracker policy driven open loop with
    ``settings`` set on its phase estimator."""
    d = demos[fold]
    durations = np.array([x.duration for x in demos])
    motion, _ = test_motion(d, "speed_change", durations, fold)
    t = motion.times(d.dt)
    rows = observe(motion.wrist(t), 3, noise_std=0.001)
    z_true = motion.phase(t)
    pol = make_policy("online-tracker", model, rng=0, terminal_correction=False)
    for name, value in settings.items():
        setattr(pol.phase, name, value)
    cmds = _drive(pol, rows, d.q[0], d.dt)
    assert np.all(np.isfinite(cmds))
    log = pol.phase.track_log
    second = (z_true >= 0.6) & (z_true < 0.95)  # after the change, before the end of the reach
    return float(np.sqrt(np.mean((log[second, 1] - z_true[second]) ** 2)))


@pytest.mark.parametrize("fold", [0, 1])  # fast then slow, slow then fast
def test_the_speed_warped_clock_follows_a_change_of_speed(model, demos, fold):
    err = {warp: _phase_error_after_change(model, demos, fold, speed_warp=warp) for warp in (False, True)}
    # the clock that runs at the person's speed relative to the first part of the reach brings the
    # linear phase nearer the true one after the change; by far when the person speeds up, less
    # when they slow down (the tracker's speed follows a slowdown late: its moving particles'
    # speed drifts down by the log-speed random walk only)
    assert err[True] < err[False], err
    if fold == 1:
        assert err[True] < 0.5 * err[False], err


@pytest.mark.parametrize("fold", [1])  # slow then fast
def test_the_phase_warped_clock_follows_a_change_of_speed(model, demos, fold):
    # the "phase" warp (clock time = tracker phase / the clock's speed, the tracker started from
    # the refined proposal) brings the clock's linear phase nearer the true one after a speed-up;
    # after a slowdown (fold 0) it does not here: beyond warp_until the clock keeps its averaged
    # rate, and on this small demo set that rate overshoots the slowdown
    err = {warp: _phase_error_after_change(model, demos, fold, speed_warp=warp, proposal_start=warp == "phase")
           for warp in ("off", "phase")}
    assert err["phase"] < err["off"], err


def test_make_policy_passes_refine_to_the_tracker(model):
    # `--refine` reaches every online estimator, the tracker included (its start gate and proposal)
    for r in (0, 2):
        assert make_policy("online-tracker", model, rng=0, refine=r, terminal_correction=False).phase.refine == r


def test_the_online_predictors_log_evidence_is_that_of_its_prediction(model, demos):
    rows = demos[0].trajectory()[:60, :3]
    on = model.sampler.online(dims=[0, 1, 2], n_samples=8, rng=0)
    for r in rows:
        on.update(r)
    assert on.log_evidence == pytest.approx(on.predict(out_dims=[0]).log_evidence, rel=1e-12, abs=1e-9)


def _drive_condition(model, demos, fold, condition, **settings):
    d = demos[fold]
    motion, _ = test_motion(d, condition, np.array([x.duration for x in demos]), fold)
    t = motion.times(d.dt)
    rows = observe(motion.wrist(t), 1, noise_std=0.001)
    pol = make_policy("online-tracker", model, rng=0, terminal_correction=False)
    for name, value in settings.items():
        setattr(pol.phase, name, value)
    return _drive(pol, rows, d.q[0], d.dt), pol, motion.phase(t)


@pytest.mark.parametrize("fold", [2, 3])
def test_detect_leaves_a_constant_speed_movement_on_the_clock_exactly(model, demos, fold):
    # a movement at one speed is explained at least as well by the one linear phase: no change
    # is seen, and the commands are those of the clock without the warp, bit for bit
    off, _, _ = _drive_condition(model, demos, fold, "nominal", proposal_start=True, speed_warp="off")
    on, pol, _ = _drive_condition(model, demos, fold, "nominal", proposal_start=True, speed_warp="detect")
    assert pol.phase.change_at_ is None, pol.phase.log_bayes_
    np.testing.assert_array_equal(on, off)


@pytest.mark.parametrize("fold", [0, 1])  # fast then slow, slow then fast
def test_detect_sees_a_change_of_speed_in_the_first_half(model, demos, fold):
    cmds, pol, z_true = _drive_condition(model, demos, fold, "speed_change", proposal_start=True,
                                         speed_warp="detect")
    assert np.all(np.isfinite(cmds))
    t_change = pol.phase.change_at_
    assert t_change is not None and pol.phase.log_bayes_ >= pol.phase.change_evidence
    assert z_true[int(round(t_change / demos.dt))] < 0.5, t_change


@pytest.mark.parametrize("fold", [0, 1])  # fast then slow, slow then fast
def test_the_accelerating_phase_follows_a_change_of_speed(model, demos, fold):
    # after the detected change the plan's phase is the accelerating phase conditioned on every
    # row: nearer the true phase after the change than the one linear phase of the whole history
    err = {warp: _phase_error_after_change(model, demos, fold, speed_warp=warp, proposal_start=True)
           for warp in ("off", "detect")}
    assert err["detect"] < 0.5 * err["off"], err
