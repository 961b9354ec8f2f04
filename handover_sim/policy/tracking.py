"""The continuous mode with a phase tracker: a phase that can stop, and a robot that waits.

:class:`Tracking` is a phase estimator (see :mod:`handover_sim.policy.phase`) that runs
:class:`handover_sim.promp.track.PhaseTracker` (a particle filter over the phase with moving /
stopped modes and a drifting speed, the ProMP as its observation model) on every wrist row. Where
the plan's phase comes from is ``phase_source``:

``"clock"`` (the default)
    The continuous mode (:class:`~handover_sim.policy.phase.Continuous`: the paper's linear phase,
    re-planned every control step, samples redrawn around the posterior) on a *movement clock*:
    a row in which the tracker sees the person stand still (p(stopped) >= ``hold_p_stopped``) is
    not fed to it, its clock stands still, and the robot holds its last command, so it never
    advances toward a person who waits; when the tracker sees the person move again, the rows
    reach the continuous mode again and the robot resumes from its command. Its plans are on the
    clock's rows and are shifted onto the control steps. A person who stands still where the
    demonstrations handed over (the cup estimate inside the model's ``cup_box``) is offering the
    cup, not pausing on the way: those rows are fed, as the continuous mode takes them. With
    ``speed_warp`` (off by default) the clock also runs at the person's speed relative to the first part of the
    reach (the tracker's phase speed of its moving particles over their mean while the clock's
    phase was 0.1-0.3; the rows interpolated in time onto the clock's grid), so that the linear
    phase sees a person who slows down or speeds up at the speed it saw first; at the handover
    place and after a stop the clock runs at 1. With no stop and no change of speed seen, the policy is the
    continuous mode. ``speed_warp="detect"`` (the default) warps nothing until the rows show a change of speed
    (a log Bayes factor of the tracker's motion model over the one linear phase of the whole
    history, :meth:`Tracking._change_seen`); from then on the plan's phase is an accelerating
    phase z = a t + b t^2 (the multi-parameter phase of eq. 11 with phi = (1, 2 t)) conditioned
    on every row from the start (:meth:`Tracking._start_accel`). A movement at one speed keeps
    the clock exactly.
``"particles"``
    The robot's rows k and k + 1 from the tracker's moment-matched mixture over its particles
    (eq. 23-26). While stopped (before phase ``hold_until``) the robot holds; stopped in the
    handover region its plan's phase goes on to 1 at the person's mean speed before the stop or
    the mean training speed, whichever is faster; after a stop the plan's phase follows the
    tracker's, never backward, and at most at ``resume_speed`` times the mean speed before it.
    Measured worse in the closed loop than ``"clock"`` (the particles' phase lags or runs ahead
    late in the reach, where the wrist barely moves and each particle's weight posterior absorbs
    a wrong phase).

Both start the robot as the continuous mode does, and judge the movement then with the continuous
mode's refined evidence estimate (a movement faster or slower than any learned one is not declined
for lack of a prior particle that follows it; :meth:`Tracking._begin` for ``"particles"``). A row
the tracker rejects as an outlier (degenerate weights: every particle at -inf log likelihood)
reaches the clock as an occluded row, or holds the last plan (``"particles"``); a non-finite
prediction keeps the last plan; the commands never become NaN.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from handover_sim.errors import HandoverSimError, InvalidInputError, UnknownNameError
from handover_sim.policy.model import WRIST_DIMS, InteractionModel
from handover_sim.policy.phase import Continuous, PhaseUpdate, check_int, GatedEstimator, evidence_per_coord
from handover_sim.policy.wrist import MotionStart, WristHistory
from handover_sim.promp.gaussian import mvn_logpdf, sample_mvn
from handover_sim.promp.posterior import Prediction
from handover_sim.promp.phase import AcceleratingPhase
from handover_sim.policy.corrections import in_box
from handover_sim.promp.track import PhaseTracker, TrackPrediction, check_rate

__all__ = ["Tracking", "PHASE_SOURCES", "SPEED_WARPS"]

#: where the plan's phase comes from (see :class:`Tracking`)
PHASE_SOURCES = ("clock", "particles")
#: how the movement clock runs while the person moves (see :class:`Tracking`, ``speed_warp``)
SPEED_WARPS = ("off", "ratio", "phase", "detect")

_NOTHING = PhaseUpdate()


def _check_unit(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise InvalidInputError(f"{name} must lie in [0, 1], got {value!r}")
    return v


class Tracking(GatedEstimator):
    """Re-plan at every control step, holding while a :class:`PhaseTracker` sees the person stopped
    (see the module text).

    Parameters
    ----------
    observe_distance : float
        Wrist displacement (m) at which the decision (the prediction the metrics judge) is
        recorded, as :class:`~handover_sim.policy.phase.PlanOnce` plans.
    n_particles : int
        Particles of the tracker (>= 2); the cost per step grows linearly with it.
    process_noise, stop_rate, resume_rate, resample_below
        The tracker's motion model (1/sqrt(s), 1/s, 1/s) and resampling threshold (fraction of
        the particle count); see :class:`PhaseTracker`.
    start_distance : float
        Displacement (m) of the mean of the last ``start_window`` observed rows from the mean of
        the first ones after which the robot starts to move (as the continuous mode).
    start_window : int
        Rows averaged for the start rule.
    hold_p_stopped : float
        Posterior probability of a stopped person from which the robot holds its posture.
    hold_until : float
        The hold applies only before this phase: at the end of the reach the wrist barely moves
        and a stop cannot be told from arrival.
    resume_speed : float
        After a stop, the plan's phase advances at most at this factor times the tracked speed
        before the stop.
    path_every : int
        Control steps between refreshes of the predicted wrist path (for the corrections that
        use it).
    refine, refine_floor, start_samples : int, float, int
        The continuous mode's refinement and sample count: of the clock (``"clock"``), or of the
        start, which judges the movement's evidence and starts the particles from the refined
        phase posterior (``"particles"``, see :meth:`_begin`).
    phase_source : str
        ``"clock"`` or ``"particles"`` (:data:`PHASE_SOURCES`; see the module text).
        ``hold_until`` and ``resume_speed`` apply to ``"particles"`` only.
    speed_warp : bool or str
        ``"clock"``: how a change of the person's speed reaches the plan (see the module text).
        ``"detect"`` (the default): the clock at 1 until a change of speed is seen, then the
        accelerating phase. ``"off"``: the clock at 1 always. ``"ratio"``: the clock runs at
        the tracker's speed ratio; ``"phase"``: the clock's position is the tracker's phase
        over one constant speed (:meth:`_phase_rate`); both warp from the start and distort a
        movement at one speed that the tracker follows late. A string of
        :data:`SPEED_WARPS`; True is ``"ratio"``, False ``"off"``.
    max_warp : float
        Largest clock rate (clock steps per control step).
    warp_until : float
        ``"phase"``: from this tracker phase on, the clock keeps the rate it had, averaged over
        the last ``warp_window`` s of the warp (the tracker's phase is weakly determined where
        the wrist barely moves). ``"detect"``: the test for a change of speed runs only before
        this tracker phase.
    warp_window : float
        ``"phase"``: time constant (s, > 0) of that exponential average.
    warp_after_stop : bool
        ``"phase"``: go on warping after the person has stopped (else the clock runs at 1).
    proposal_start : bool
        ``"clock"``: when the robot starts, start the tracker anew from the clock's refined
        phase posterior (``ProMP.proposal_from``, p / q weights, the rows so far fed again), as
        :meth:`_begin` does for ``"particles"``, so that its speed is that of a movement faster
        or slower than any learned one from the start (the default; the change test of
        ``"detect"`` compares the two evidences from then on).
    change_evidence : float
        ``"detect"``: the log Bayes factor (nats, > 0) of the tracker's motion model over the
        one linear phase, on the rows since the robot's start, from which a change of speed is
        seen (:meth:`_change_seen`).
    """

    name = "online-tracker"
    #: the default particle count
    DEFAULT_N_PARTICLES = 32

    def __init__(self, *, observe_distance: float = 0.5, n_particles: int = DEFAULT_N_PARTICLES,
                 process_noise: float = 0.3, stop_rate: float = 1.0, resume_rate: float = 1.0,
                 resample_below: float = 0.5, start_distance: float = 0.03, start_window: int = 10,
                 hold_p_stopped: float = 0.5, hold_until: float = 0.9, resume_speed: float = 1.0,
                 path_every: int = 10, refine: int = 4, refine_floor: float = 0.3,
                 start_samples: int = Continuous.DEFAULT_N_SAMPLES, phase_source: str = "clock",
                 speed_warp: bool | str = "detect", max_warp: float = 2.5, warp_until: float = 0.7, warp_window: float = 0.6, warp_after_stop: bool = False,
                 proposal_start: bool = True, change_evidence: float = 10.0):
        super().__init__(observe_distance=observe_distance, n_samples=n_particles, refine=refine,
                         refine_floor=refine_floor)
        self.start_samples = check_int("start_samples", start_samples, 1)
        if phase_source not in PHASE_SOURCES:
            raise UnknownNameError("phase source", phase_source, PHASE_SOURCES)
        self.phase_source = phase_source
        self.speed_warp = speed_warp
        self.proposal_start = bool(proposal_start)
        self.warp_until = _check_unit("warp_until", warp_until)
        self.warp_window = check_rate("warp_window (s)", warp_window)
        self.warp_after_stop = bool(warp_after_stop)
        if self.warp_window == 0:
            raise InvalidInputError(f"warp_window must be a finite time > 0 (s), got {warp_window!r}")
        self.max_warp = check_rate("max_warp", max_warp)
        number = isinstance(change_evidence, (int, float, np.integer, np.floating)) and not isinstance(change_evidence, bool)
        self.change_evidence = float(change_evidence) if number else math.nan
        if not math.isfinite(self.change_evidence) or self.change_evidence <= 0:
            raise InvalidInputError(f"change_evidence must be a finite log Bayes factor > 0 (nats), got "
                                    f"{change_evidence!r}")
        self.n_particles = check_int("n_particles", n_particles, 2)
        # the tracker's motion model, checked here so that a bad value fails when the policy is made
        self.process_noise = check_rate("process_noise (1/sqrt(s))", process_noise)
        self.stop_rate = check_rate("stop_rate (1/s)", stop_rate)
        self.resume_rate = check_rate("resume_rate (1/s)", resume_rate)
        self.resample_below = _check_unit("resample_below", resample_below)
        self.start_distance = float(start_distance)
        self.start_window = check_int("start_window (rows)", start_window, 1)
        self.hold_p_stopped = _check_unit("hold_p_stopped", hold_p_stopped)
        self.hold_until = _check_unit("hold_until", hold_until)
        self.path_every = check_int("path_every (steps)", path_every, 1)
        self.resume_speed = float(resume_speed)
        if not math.isfinite(self.resume_speed) or self.resume_speed <= 0:
            raise InvalidInputError(f"resume_speed must be a finite factor > 0, got {resume_speed!r}")

    @property
    def speed_warp(self) -> str:
        """How the clock runs while the person moves: one of :data:`SPEED_WARPS` (True is
        ``"ratio"``, False ``"off"``)."""
        return self._speed_warp

    @speed_warp.setter
    def speed_warp(self, value) -> None:
        if isinstance(value, (bool, np.bool_)):
            value = "ratio" if value else "off"
        if value not in SPEED_WARPS:
            raise UnknownNameError("speed warp", value, SPEED_WARPS)
        self._speed_warp = value

    def reset(self, model: InteractionModel, *, dt: float, rng: np.random.Generator,
              wrist_path: bool = False) -> None:
        super().reset(model, dt=dt, rng=rng, wrist_path=wrist_path)
        # the "clock" phase: the continuous mode on the rows in which the person moves
        self._clock = Continuous(observe_distance=self.observe_distance, n_samples=self.start_samples,
                                 refine=self.refine, refine_floor=self.refine_floor,
                                 start_distance=self.start_distance, start_window=self.start_window)
        self._clock.reset(model, dt=dt, rng=rng, wrist_path=wrist_path)
        self._moved = WristHistory()  # the rows fed to it
        self._offset = 0  # control step minus clock step
        self._tau = -1.0  # clock position, in clock steps (the first row is clock step 0)
        self._y_prev = None  # the last row given to the clock
        self._zdot_base, self._zdot_sum, self._zdot_n = None, 0.0, 0
        self._alpha_ref = None  # the clock's speed ("phase" warp; "detect": at the change), 1/s
        self._rate_avg, self._warp_done = 1.0, False
        self.change_at_ = None  # time (s) at which "detect" saw a change of speed, or None
        self.log_bayes_ = 0.0  # the last test's log Bayes factor (tracker over linear phase)
        self._bayes0 = None
        self._hist_z = []
        self._accel, self._accel_frozen = None, False  # the accelerating phase's predictor ("detect")
        self.n_skipped_ = 0
        self.tracker_ = PhaseTracker(
            model.sampler, dims=WRIST_DIMS, n_particles=self.n_particles,
            process_noise=self.process_noise, stop_rate=self.stop_rate, resume_rate=self.resume_rate,
            resample_below=self.resample_below, rng=rng)
        self._start = MotionStart(distance=self.start_distance, window=self.start_window)
        self._path_at = None
        self.n_outliers_ = 0
        self.n_held_ = 0
        self.n_offering_ = 0
        self._zdot_ref = 0.0
        self._z_plan = 0.0
        #: per control step: (t, z_mean, z_sd, p_stopped, zdot_mean), the tracker's estimate
        self.log_: list[tuple[float, float, float, float, float]] = []

    @property
    def tracker(self) -> PhaseTracker:
        """The episode's phase tracker."""
        return self.tracker_

    @property
    def track_log(self) -> np.ndarray:
        """The tracker's estimate per control step, shape (T, 5): t (s), z mean, z sd, p(stopped),
        zdot mean (1/s)."""
        return np.array(self.log_, dtype=float).reshape(-1, 5)

    def _rows_to_end(self, st) -> int:
        """Rows until the phase reaches 1 at the current mean speed (at most the model's longest
        duration)."""
        cap = int(math.ceil(self.model_.promp.max_duration_ / self.dt_))
        rows = max(0.0, 1.0 - st.z_mean) / max(st.zdot_mean, 1e-12) / self.dt_
        return int(min(cap, math.ceil(rows))) + 1 if math.isfinite(rows) else cap + 1

    def _prediction(self, k: int, tp, st, *, n_rows: int) -> Prediction | None:
        """A Prediction of ``n_rows`` rows from the tracker's prediction ``tp`` placed at rows k...;
        None if it is not finite where it was computed."""
        rows = k + tp.steps
        D = tp.mean.shape[1]
        mean = np.full((n_rows, D), np.nan)
        var = np.full((n_rows, D), np.nan)
        z = np.full(n_rows, np.nan)
        mean[rows] = tp.mean
        var[rows] = tp.var
        z[rows] = tp.z_mean
        cols = np.flatnonzero(np.isfinite(tp.mean[0]))
        if not (np.all(np.isfinite(tp.mean[:, cols])) and np.all(np.isfinite(tp.z_mean))):
            return None
        w = self.tracker_.weights
        alpha = self.tracker_.particles["alpha"]
        rate = max(st.zdot_mean, 1e-6)
        t_now = k * self.dt_
        duration = t_now + max(0.0, 1.0 - st.z_mean) / rate
        with np.errstate(divide="ignore"):
            durations = t_now + np.maximum(0.0, 1.0 - self.tracker_.particles["z"]) / np.maximum(alpha[:, 0], 1e-6)
            logw = np.log(w)
        return Prediction(
            t=np.arange(n_rows) * self.dt_, dt=self.dt_, mean=mean, var=var, cov=None,
            duration=float(duration), durations=durations, phase_samples=alpha, weights=w,
            log_weights=logw, log_evidence=float(st.log_evidence), alpha_mean=np.asarray(st.alpha_mean),
            z_mean=z, n_observed=int(st.n_rows))

    def _evidence(self, st, wrist: WristHistory) -> float:
        return float(st.log_evidence / max(1, wrist.n_finite))

    def update(self, obs, wrist: WristHistory) -> PhaseUpdate:
        if self.phase_source == "clock":
            return self._update_clock(obs, wrist)
        return self._update_particles(obs, wrist)

    def _update_clock(self, obs, wrist: WristHistory) -> PhaseUpdate:
        """The continuous mode's linear phase on the movement clock: rows in which the tracker
        sees the person stand still (p(stopped) >= ``hold_p_stopped``, the cup outside the
        demonstrations' handover region) are not fed to it, its clock stands still and the robot
        holds; otherwise as :class:`~handover_sim.policy.phase.Continuous`."""
        y = np.asarray(obs.wrist, dtype=float)
        st = self.tracker_.update(y, self.dt_)
        if st.outlier:
            self.n_outliers_ += 1
        if self._accel is not None:
            if self._accel_frozen or not self._stands_still(st, wrist):
                return self._update_accel(obs, wrist, st)
            self._back_to_clock()  # a stop: the accelerating phase cannot stand still, the clock can
        upd = None
        offering = False
        if self._clock.planned_ and not st.outlier and st.p_stopped >= self.hold_p_stopped:
            cup = wrist.cup_estimate(self.model_.cup_offset, window=self.start_window)
            offering = cup is not None and in_box(cup, self.model_.cup_box)
            if not offering:
                self._offset = int(obs.step) - (len(self._moved) - 1)
                self._y_prev = None  # the clock resumes from the next row
                self.n_held_ += 1
                upd = PhaseUpdate(hold=True)  # the person stands still: keep the posture
        if upd is None and self._clock.frozen_:
            upd = _NOTHING
        if upd is not None:
            self.log_.append((float(obs.t), *self._clock_phase(), st.p_stopped, 0.0))
            return upd
        # a row the tracker rejects (no particle can explain it) reaches the clock as occluded
        y_clock = np.full_like(y, np.nan) if st.outlier else y
        if self.speed_warp == "detect" and self.change_at_ is None:
            self._hist_z.append(st.z_mean)  # the tracker's phase at the row fed one for one
            if self._change_seen(st):
                self.change_at_ = float(obs.t)
                self._start_accel(float(obs.t))
                return self._update_accel(obs, wrist, st)
        rate = 1.0 if offering else self._clock_rate(st)
        tau0, tau1 = self._tau, self._tau + rate
        upd = _NOTHING
        while len(self._moved) <= tau1 + 1e-9 and not self._clock.frozen_:
            # the clock's rows passed in this step, the wrist interpolated in time between rows
            s = 1.0 if tau1 - tau0 < 1e-12 else min(1.0, (len(self._moved) - tau0) / (tau1 - tau0))
            row = y_clock if s >= 1.0 or self._y_prev is None else self._y_prev + s * (y_clock - self._y_prev)
            self._moved.append(row)
            k = len(self._moved) - 1
            u = self._clock.update(dataclasses.replace(obs, step=k, t=k * self.dt_, wrist=row), self._moved)
            if u.prediction is not None or u.final or upd.prediction is None:
                upd = u
        self._tau = tau1
        self._y_prev = y_clock
        if self.proposal_start and self._clock.planned_ and not self.planned_ and not self._clock.declined_:
            # the robot starts: the tracker is started anew from the clock's refined phase
            # posterior (as _begin does for "particles") and fed the rows so far again
            self.tracker_.reset(self.rng_, proposal=self.model_.sampler.proposal_from(self._clock.online_))
            for y_row in wrist.array():
                st = self.tracker_.update(y_row, self.dt_)
        self._offset = int(obs.step) - (len(self._moved) - 1)
        z, sd = self._clock_phase()
        self.log_.append((float(obs.t), z, sd, st.p_stopped, float(self._clock.online_.phase_samples[:, 0]
                                                                   @ self._clock.online_.weights)))
        self.declined_ = self._clock.declined_
        self.planned_ = self._clock.planned_
        if self.decision_ is None and self._clock.decision_ is not None:
            self.decision_ = dict(self._clock.decision_, t=obs.t, step=obs.step)
            self.decision_["prediction"] = self._shift(self.decision_["prediction"])
        return upd._replace(prediction=self._shift(upd.prediction),
                            wrist_path=self._shift_rows(upd.wrist_path))

    def _clock_rate(self, st) -> float:
        """Clock steps per control step: 1, or with ``speed_warp`` the tracker's phase speed of
        its moving particles over their mean speed early in the reach (clock phase 0.1-0.3), so
        that the clock's linear phase sees a person who slows down or speeds up at the speed it
        saw first."""
        if self.speed_warp == "phase":
            return self._phase_rate(st)
        if self.speed_warp in ("off", "detect") or not self._clock.planned_ or self.n_held_:
            # after a stop the clock runs at 1: the resumed particles carry the speed they had
            # before the stop, not the person's after it
            return 1.0
        speed = st.zdot_mean / max(1.0 - st.p_stopped, 1e-6)  # stopped particles have zdot 0
        if self._zdot_base is None:
            z, _ = self._clock_phase()
            if z >= 0.1:
                self._zdot_sum += speed
                self._zdot_n += 1
            if z >= 0.3 and self._zdot_n:
                self._zdot_base = self._zdot_sum / self._zdot_n
            return 1.0
        return float(np.clip(speed / max(self._zdot_base, 1e-9), 0.0, self.max_warp))

    def _phase_rate(self, st) -> float:
        """The "phase" warp: the clock's position is the tracker's phase over one constant speed,
        tau = z_tracker / alpha_ref (alpha_ref: the clock's posterior mean phase speed when the
        robot starts), so that the linear phase z = alpha tau (eq. 1) is fed a movement at one
        speed whatever speeds the person changes between; the clock never runs backward and at
        most ``max_warp`` clock steps per control step."""
        if not self._clock.planned_ or (self.n_held_ and not self.warp_after_stop):
            return 1.0
        if st.outlier or st.z_mean >= self.warp_until or self._warp_done:
            # late in the reach the wrist barely moves and the tracker's phase is weakly
            # determined: the clock keeps the rate it had over the last part of the warp
            self._warp_done = self._warp_done or st.z_mean >= self.warp_until
            return self._rate_avg
        if self._alpha_ref is None:
            on = self._clock.online_
            self._alpha_ref = max(float(on.weights @ on.phase_samples[:, 0]), 1e-6)
        target = st.z_mean / (self._alpha_ref * self.dt_)
        rate = float(np.clip(target - self._tau, 0.0, self.max_warp))
        g = min(1.0, self.dt_ / self.warp_window)  # exponential average over warp_window s
        self._rate_avg += g * (rate - self._rate_avg)
        return rate

    def _change_seen(self, st) -> bool:
        """The "detect" test of a change of speed, once per row until it is seen.

        A model comparison on the same rows (eq. 20 for both models): the log evidence of the
        rows so far under the tracker's motion model (a speed that drifts, stops) against the
        continuous mode's, one linear phase z = alpha t for the whole history (eq. 1, 19-22),
        counted from the robot's start (where the two estimates already differ by what their
        samples cover). A movement at one speed is explained at least as well by the one speed,
        the simpler model; a change of speed is not, and the log Bayes factor grows with every
        row after it. Tested while the tracker's phase is determined (before ``warp_until``),
        before any stop and before the clock's phase reaches 1, on rows fed to the clock one for
        one; a change counts from a factor of ``change_evidence`` on.
        """
        if (self.speed_warp != "detect" or self.change_at_ is not None or not self._clock.planned_
                or self.n_held_ or self._clock.frozen_ or st.outlier or st.z_mean >= self.warp_until):
            return False
        b = float(st.log_evidence - self._clock.online_.log_evidence)
        if self._bayes0 is None:
            self._bayes0 = b
        self.log_bayes_ = b - self._bayes0
        return self.log_bayes_ >= self.change_evidence

    def _accel_samples(self, mean, cov, n: int, mean2=None):
        """Samples (n, 2) of the accelerating phase from N(mean, cov) and their log importance
        weights log p(b) - log q(a, b).

        The prior: flat in the initial speed a (the tracker follows movements faster or slower
        than the learned ones), and a normal b of mean 0 and standard deviation a_ref^2 (1/s^2) in
        the acceleration, a_ref the clock's speed at the change: at one sd the speed changes by
        2 b / a_ref = 2 a_ref over the movement's expected duration 1 / a_ref, the scale of the
        movement itself and no more
        (the demonstrations are at one speed each and teach no acceleration). Without it a
        change seen early, on a few tenths of a second of rows, leaves b unbounded.
        """
        if mean2 is None:
            a = sample_mvn(mean, cov, n, self.rng_)
        else:  # an equal mixture of N(mean, cov) and N(mean2, cov)
            a = np.concatenate([sample_mvn(mean, cov, n - n // 2, self.rng_), sample_mvn(mean2, cov, n // 2, self.rng_)])
        a = self._accel_phase.clip_samples(a, self.model_.promp.max_duration_)
        s_b = self._alpha_ref ** 2
        log_pb = -0.5 * (a[:, 1] / s_b) ** 2 - math.log(s_b * math.sqrt(2.0 * math.pi))
        log_q = mvn_logpdf(a, mean, cov)
        if mean2 is not None:
            log_q = np.logaddexp(log_q, mvn_logpdf(a, mean2, cov)) - math.log(2.0)
        return a, log_pb - log_q

    def _accel_refit(self, rows: np.ndarray) -> None:
        """New samples around the accelerating phase's weighted posterior (mean and covariance
        plus a floor, spread by 2 as ``ProMP.proposal_from`` does), all rows taken in at once."""
        on = self._accel
        a, w = on.phase_samples, on.weights
        m = w @ a
        d = a - m
        floor = (self._accel_floor * max(self.refine_floor / 2 ** self._accel_n, self._clock.min_resample_floor)) ** 2
        cov = 4.0 * ((w[:, None] * d).T @ d + np.diag(floor))
        alphas, log_iw = self._accel_samples(m, cov, self.start_samples)
        self._accel = self.model_.sampler.online_phase(self._accel_phase, alphas, dims=list(WRIST_DIMS),
                                                      dt=self.dt_, log_iw=log_iw, observed=rows)
        self._accel_n += 1
        self._accel_at = len(rows)

    def _start_accel(self, t_now: float) -> None:
        """At a detected change: the plan's phase becomes the accelerating phase z = a t + b t^2
        (:class:`~handover_sim.promp.phase.AcceleratingPhase`, eq. 11 with phi = (1, 2 t)) on
        all rows from the start, its samples first drawn around the least-squares fit of that
        curve to the tracker's phase so far and refined by ``refine`` rounds of importance
        resampling on the ProMP's likelihood of the rows (eq. 19-22)."""
        rows = self._moved.array()
        z = np.asarray(self._hist_z[: len(rows)], dtype=float)
        t = np.arange(len(z)) * self.dt_
        X = np.column_stack([t, t * t])
        coef, *_ = np.linalg.lstsq(X, z, rcond=None)
        a0 = max(float(coef[0]), 1.0 / self.model_.promp.max_duration_)
        on = self._clock.online_
        self._alpha_ref = max(float(on.weights @ on.phase_samples[:, 0]), 1.0 / self.model_.promp.max_duration_)
        self._n_at_change = len(rows)
        # the prior's scale of the speed and its change over the time so far: the floor of the
        # proposal's spread (a fraction of it, as the continuous mode's refinement floors are)
        self._accel_floor = np.array([a0, a0 / max(t_now, self.dt_)])
        self._accel_phase = AcceleratingPhase(t_max=self.model_.promp.max_duration_)
        self._accel_n = 0
        cov = np.diag((self.refine_floor * self._accel_floor) ** 2)
        # half the samples around the fit to the tracker's phase, half around the clock's one
        # speed (no acceleration): the tracker's early phase can lag a movement faster than the
        # learned ones, and its fit then shows an acceleration that is not there
        alphas, log_iw = self._accel_samples(np.array([a0, float(coef[1])]), cov, self.start_samples,
                                             mean2=np.array([self._alpha_ref, 0.0]))
        self._accel = self.model_.sampler.online_phase(self._accel_phase, alphas, dims=list(WRIST_DIMS),
                                                      dt=self.dt_, log_iw=log_iw, observed=rows)
        for _ in range(self.refine):
            self._accel_refit(rows)
        self._accel_n = 0
        self._accel_at = len(rows)

    def _back_to_clock(self) -> None:
        """At a stop after a detected change (a pause, which z = a t + b t^2 cannot follow): the
        accelerating phase is dropped and the clock takes the rows since the change, one per
        control step as before it, so that it holds through the stop and resumes as without a
        change."""
        for r in self._moved.array()[self._n_at_change:]:
            try:
                self._clock.online_.update(r)
            except HandoverSimError:
                self._clock.frozen_ = True
                break
        self._tau = float(len(self._moved) - 1)
        self._y_prev = None
        self._accel = None

    def _stands_still(self, st, wrist: WristHistory) -> bool:
        """The tracker sees the person stand still (p(stopped) >= ``hold_p_stopped``) outside the
        demonstrations' handover region."""
        if st.outlier or st.p_stopped < self.hold_p_stopped:
            return False
        cup = wrist.cup_estimate(self.model_.cup_offset, window=self.start_window)
        return not (cup is not None and in_box(cup, self.model_.cup_box))

    def _update_accel(self, obs, wrist: WristHistory, st) -> PhaseUpdate:
        """After a detected change: the row to the accelerating-phase predictor, the plan's rows
        k, k + 1 from it (control step k: its rows are the control steps' since the start), its
        samples drawn anew every ``resample_every`` rows as the continuous mode's; no more plans
        once its phase reaches 1. (A stop goes back to the clock first: :meth:`_back_to_clock`.)"""
        if self._accel_frozen:
            self.log_.append((float(obs.t), *self.log_[-1][1:3], st.p_stopped, self.log_[-1][4]))
            return _NOTHING
        y = np.asarray(obs.wrist, dtype=float)
        self._moved.append(np.full_like(y, np.nan) if st.outlier else y)
        try:
            self._accel.update(self._moved.array()[-1])
        except HandoverSimError:
            self._accel_frozen = True  # the movement outlasts the model's longest duration
            self.log_.append((float(obs.t), *self.log_[-1][1:3], st.p_stopped, self.log_[-1][4]))
            return PhaseUpdate(final=True)
        if self.refine and self._accel.n_observed - self._accel_at >= self._clock.resample_every:
            self._accel_refit(self._moved.array())
        k = self._accel.n_observed - 1
        on = self._accel
        zk = self._accel_phase.z(on.phase_samples, k + 1, self.dt_)[:, k]
        w = on.weights
        zm = float(w @ zk)
        self.log_.append((float(obs.t), zm, math.sqrt(max(float(w @ (zk - zm) ** 2), 0.0)), st.p_stopped,
                          float(w @ on.phase_samples[:, 0])))
        if self.decision_ is None and wrist.displacement_reached(self.observe_distance) is not None:
            self._record_decision(obs, on.predict(out_dims=None, return_var=True), wrist)
        pred = on.predict(out_dims=list(self.model_.robot_dims), return_var=False, horizon=k + 2, steps=[k, k + 1])
        final = bool(pred.z_mean[k] >= 1.0 - 1e-9)
        self._accel_frozen = final
        return PhaseUpdate(pred, final=final)

    def _clock_phase(self) -> tuple[float, float]:
        """Posterior mean and sd of the phase now on the movement clock (z_j = alpha_j tau, eq. 1,
        over the continuous mode's weighted phase samples)."""
        on = self._clock.online_
        tau = max(len(self._moved) - 1, 0) * self.dt_
        z = np.minimum(on.phase_samples[:, 0] * tau, 1.0)
        w = on.weights
        m = float(w @ z)
        return m, math.sqrt(max(float(w @ (z - m) ** 2), 0.0))

    def _shift_rows(self, a):
        """Rows on the movement clock -> rows on the control steps (the first row repeated)."""
        if a is None or self._offset == 0:
            return a
        if self._offset < 0:
            return a[-self._offset:]
        return np.concatenate([np.repeat(a[:1], self._offset, axis=0), a], axis=0)

    def _shift(self, pred):
        """A prediction on the movement clock as a plan on the control steps."""
        if pred is None or self._offset == 0:
            return pred
        o = self._offset
        n = pred.mean.shape[0] + o
        return dataclasses.replace(
            pred, t=np.arange(n) * self.dt_, mean=self._shift_rows(pred.mean), var=self._shift_rows(pred.var),
            z_mean=self._shift_rows(pred.z_mean), duration=pred.duration + o * self.dt_,
            durations=pred.durations + o * self.dt_)

    def _update_particles(self, obs, wrist: WristHistory) -> PhaseUpdate:
        st = self.tracker_.update(np.asarray(obs.wrist, dtype=float), self.dt_)
        self.log_.append((float(obs.t), st.z_mean, st.z_sd, st.p_stopped, st.zdot_mean))
        if st.outlier:
            self.n_outliers_ += 1
            return _NOTHING  # hold: the row was not absorbed, the last plan stays
        if not self.planned_ and not self._start.reached(wrist):
            return _NOTHING
        k = int(obs.step)
        first = not self.planned_
        if first:
            st = self._begin(wrist)
            if st is None:
                self.declined_ = True
                return _NOTHING
        path = None
        if self.want_wrist_path_ and (self._path_at is None or k - self._path_at >= self.path_every):
            tp = self.tracker_.predict(self._rows_to_end(st), out_dims=list(WRIST_DIMS), return_var=False,
                                       dt=self.dt_)
            if np.all(np.isfinite(tp.mean[:, :3])):
                path = np.empty((k + tp.steps.size, 3))
                path[k:] = tp.mean[:, :3]
                path[:k] = tp.mean[0, :3]  # rows before now are not used
                self._path_at = k
        at_decision = self.decision_ is None and wrist.displacement_reached(self.observe_distance) is not None
        if at_decision:
            tp = self.tracker_.predict(self._rows_to_end(st), out_dims=None, return_var=True, dt=self.dt_)
            pred = self._prediction(k, tp, st, n_rows=k + tp.steps.size)
            if pred is not None:
                self._record_decision(obs, pred, wrist)
                self.decision_["log_evidence_per_coord"] = self._evidence(st, wrist)
        stopped = not first and st.p_stopped >= self.hold_p_stopped
        if stopped:
            cup = wrist.cup_estimate(self.model_.cup_offset, window=self.start_window)
            if cup is not None and in_box(cup, self.model_.cup_box):
                # stopped where the demonstrations handed over: the person offers the cup; the
                # plan's phase goes on to 1 (re-planned every step from the tracker's posterior)
                self.n_offering_ += 1
                rate = max(self.model_.mean_alpha, self._zdot_ref)
                return self._plan_at(k, st, self._z_plan + rate * self.dt_, rate * self.dt_, path)
            if st.z_mean < self.hold_until:
                self.n_held_ += 1
                return PhaseUpdate(wrist_path=path, hold=True)  # the person stands still: keep the posture
        if self.n_held_ == 0 and self.n_offering_ == 0:
            # the mean phase speed so far, 1/s (z / t, the linear phase fitting the movement until
            # now): the speed just before a stop is that of the slowing down into it
            self._zdot_ref = st.z_mean / max(obs.t, self.dt_)
            tp = self.tracker_.predict([0, 1], out_dims=list(self.model_.robot_dims), return_var=first,
                                       dt=self.dt_)
            pred = self._prediction(k, tp, st, n_rows=k + 2)
            if pred is None:
                return PhaseUpdate(wrist_path=path)
            self._z_plan = float(tp.z_mean[0])
            self.planned_ = True
            return PhaseUpdate(pred, wrist_path=path)
        # after a stop: the plan's phase follows the tracker's, never backward, and advances at
        # most at resume_speed times the mean speed before the stop
        cap = self.resume_speed * self._zdot_ref * self.dt_
        z0 = min(max(st.z_mean, self._z_plan), self._z_plan + cap)
        return self._plan_at(k, st, z0, max(0.0, min(st.zdot_mean * self.dt_, cap)), path)

    def _plan_at(self, k: int, st, z0: float, dz: float, path) -> PhaseUpdate:
        """A plan of rows k, k + 1 at phases z0 and z0 + dz (clipped to [0, 1]) from the tracker's
        moment-matched weights (:meth:`PhaseTracker.predict_at`); the last plan stays if it is not
        finite."""
        z = np.clip([z0, z0 + dz], 0.0, 1.0)
        mean = self.tracker_.predict_at(z, out_dims=list(self.model_.robot_dims))
        tp = TrackPrediction(steps=np.arange(2), t=np.arange(2) * self.dt_, z_mean=z, z_var=np.zeros(2),
                             mean=mean, var=np.full_like(mean, np.nan))
        pred = self._prediction(k, tp, st, n_rows=k + 2)
        if pred is None:
            return PhaseUpdate(wrist_path=path)
        self._z_plan = float(z[0])
        return PhaseUpdate(pred, wrist_path=path)

    def _begin(self, wrist: WristHistory):
        """The start of the robot's motion: judge the movement and start the particles on it.

        The evidence of the rows so far is estimated as the continuous mode's first plan estimates
        it (``start_samples`` phases refined by ``refine`` rounds of importance resampling), the
        estimate the model's evidence threshold is calibrated with; a movement below it fits no
        learned phase (None: decline). Then the particles are drawn anew from a proposal around
        that phase posterior, weighted by p(alpha) / q(alpha), and the rows so far fed again: the
        prior's particles alone would leave a movement faster or slower than any learned one
        without a particle that follows it. Returns the tracker's state after the rows.
        """
        promp, rows = self.model_.sampler, wrist.array()
        pred = promp.predict(rows, self.dt_, dims=list(WRIST_DIMS), n_samples=self.start_samples,
                             rng=self.rng_, refine=self.refine, refine_floor=self.refine_floor,
                             return_var=False, out_dims=[0], steps=[0])  # evidence and phase posterior
        if evidence_per_coord(pred, wrist) < self.model_.evidence_threshold:
            return None
        self.tracker_.reset(self.rng_, proposal=promp.proposal_from(pred))
        st = None
        for y in rows:
            st = self.tracker_.update(y, self.dt_)
        self.log_[-1] = (self.log_[-1][0], st.z_mean, st.z_sd, st.p_stopped, st.zdot_mean)
        return st

    def complete(self, plan):
        """The plan with all its rows ("clock": as the continuous mode completes it, on the control
        steps); a "particles" plan holds the rows it is used for (the command of a step beyond
        them is its last row)."""
        if self.phase_source == "clock" and plan is not None and not np.all(np.isfinite(plan.mean[:, 3:10])):
            if self._accel is not None:
                return self._accel.predict(out_dims=list(self.model_.robot_dims), return_var=False)
            return self._shift(self._clock.complete(plan))
        return plan
