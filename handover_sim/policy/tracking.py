"""The continuous mode with a phase tracker: re-plan every control step from a particle filter.

:class:`Tracking` is a phase estimator (see :mod:`handover_sim.policy.phase`) that follows the
phase with :class:`handover_sim.promp.track.PhaseTracker` instead of the online predictor's fixed
phase samples. The tracker's particles carry a phase z, a moving / stopped mode and a speed that
drifts, so a person who slows down, speeds up or pauses half-way stays matched; at every control
step the robot's joints for rows k and k + 1 are the tracker's moment-matched mixture over its
particles (eq. 23-26), handed to :class:`~handover_sim.policy.policy.HandoverPolicy` as a re-plan
exactly as :class:`~handover_sim.policy.phase.Continuous` hands its plans.

Safe waiting: while the tracker's posterior probability that the person stands still is at least
``hold_p_stopped`` (and the phase is before ``hold_until``), no new plan is handed over, so the
robot keeps the last commanded posture and never advances toward the person; the tracker keeps
taking in rows, and the first step at which the person is seen moving again brings a new plan
(which starts from the robot's command, so the resumption is smooth). A person who stands still
where the demonstrations handed over (the cup estimate inside the model's ``cup_box``) is offering
the cup, not pausing on the way: near the end of a reach the wrist barely moves and a stop cannot
be told from a slower phase, so the robot then finishes its reach, from the tracked phase to 1 at
the person's mean speed before any stop or the mean training speed, whichever is faster (the
tracker's mean at those phases), and stops re-planning. After a stop, the plan's phase follows the
tracker's but advances no faster than ``resume_speed`` times the person's mean speed before the
stop: a tracker that runs ahead after a pause would bring the robot into the handover place before
the hand. A row the tracker rejects as
an outlier (degenerate weights: every particle at -inf log likelihood) and any non-finite
prediction also hold the last plan; the commands never become NaN.
"""

from __future__ import annotations

import math

import numpy as np

from handover_sim.errors import InvalidInputError
from handover_sim.policy.model import ROBOT_DIMS, WRIST_DIMS, InteractionModel
from handover_sim.policy.phase import PhaseUpdate, _check_int, _Estimator
from handover_sim.policy.wrist import MotionStart, WristHistory
from handover_sim.promp.infer import Prediction
from handover_sim.policy.corrections import in_box
from handover_sim.promp.track import PhaseTracker, TrackPrediction

__all__ = ["Tracking"]

_NOTHING = PhaseUpdate()


def _check_unit(name: str, value) -> float:
    v = float(value)
    if not math.isfinite(v) or not 0.0 <= v <= 1.0:
        raise InvalidInputError(f"{name} must lie in [0, 1], got {value!r}")
    return v


class Tracking(_Estimator):
    """Re-plan at every control step from a :class:`PhaseTracker` (see the module text).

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
    """

    name = "online-tracker"
    #: the default particle count
    DEFAULT_N_PARTICLES = 32

    def __init__(self, *, observe_distance: float = 0.5, n_particles: int = DEFAULT_N_PARTICLES,
                 process_noise: float = 0.3, stop_rate: float = 1.0, resume_rate: float = 1.0,
                 resample_below: float = 0.5, start_distance: float = 0.03, start_window: int = 10,
                 hold_p_stopped: float = 0.5, hold_until: float = 0.9, resume_speed: float = 1.0,
                 path_every: int = 10):
        super().__init__(observe_distance=observe_distance, n_samples=n_particles, refine=0,
                         refine_floor=0.0)
        self.n_particles = _check_int("n_particles", n_particles, 2)
        self.process_noise = float(process_noise)
        self.stop_rate = float(stop_rate)
        self.resume_rate = float(resume_rate)
        self.resample_below = float(resample_below)
        self.start_distance = float(start_distance)
        self.start_window = _check_int("start_window (rows)", start_window, 1)
        self.hold_p_stopped = _check_unit("hold_p_stopped", hold_p_stopped)
        self.hold_until = _check_unit("hold_until", hold_until)
        self.path_every = _check_int("path_every (steps)", path_every, 1)
        self.resume_speed = float(resume_speed)
        if not math.isfinite(self.resume_speed) or self.resume_speed <= 0:
            raise InvalidInputError(f"resume_speed must be a finite factor > 0, got {resume_speed!r}")

    def reset(self, model: InteractionModel, *, dt: float, rng: np.random.Generator,
              wrist_path: bool = False) -> None:
        super().reset(model, dt=dt, rng=rng, wrist_path=wrist_path)
        self.tracker_ = PhaseTracker(
            model.sampler, dims=WRIST_DIMS, n_particles=self.n_particles,
            process_noise=self.process_noise, stop_rate=self.stop_rate, resume_rate=self.resume_rate,
            resample_below=self.resample_below, rng=rng)
        self._start = MotionStart(distance=self.start_distance, window=self.start_window)
        self._path_at = None
        self.n_outliers_ = 0
        self.n_held_ = 0
        self.finished_ = False
        self._zdot_ref = 0.0
        self._z_plan = 0.0
        self._z_last = 0.0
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
        mean = np.full((n_rows, 10), np.nan)
        var = np.full((n_rows, 10), np.nan)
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
        if self.finished_:
            return _NOTHING
        st = self.tracker_.update(np.asarray(obs.wrist, dtype=float), self.dt_)
        self.log_.append((float(obs.t), st.z_mean, st.z_sd, st.p_stopped, st.zdot_mean))
        if st.outlier:
            self.n_outliers_ += 1
            return _NOTHING  # hold: the row was not absorbed, the last plan stays
        if not self.planned_ and not self._start.reached(wrist):
            return _NOTHING
        k = int(obs.step)
        first = not self.planned_
        if first and self._evidence(st, wrist) < self.model_.evidence_threshold:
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
        if not first and st.p_stopped >= self.hold_p_stopped and st.z_mean < self.hold_until:
            cup = wrist.cup_estimate(self.model_.cup_offset, window=self.start_window)
            if cup is not None and in_box(cup, self.model_.cup_box):
                # stopped where the demonstrations handed over: the person offers the cup
                plan = self._finish(k, st, self._z_last)
                if plan is not None:
                    self.finished_ = True
                    return PhaseUpdate(plan, final=True, wrist_path=path)
            if self.n_held_ == 0:
                self._z_plan = self._z_last
            self.n_held_ += 1
            return PhaseUpdate(wrist_path=path, hold=True)  # the person stands still: keep the posture
        if self.n_held_ == 0:
            # the mean phase speed so far, 1/s (z / t, the linear phase fitting the movement until
            # now): the speed just before a stop is that of the slowing down into it
            self._zdot_ref = st.z_mean / max(obs.t, self.dt_)
            tp = self.tracker_.predict([0, 1], out_dims=list(ROBOT_DIMS), return_var=first, dt=self.dt_)
        else:
            tp = self._governed(st)
        pred = self._prediction(k, tp, st, n_rows=k + 2)
        self._z_last = float(tp.z_mean[0])
        if pred is None:
            return PhaseUpdate(wrist_path=path)
        self.planned_ = True
        return PhaseUpdate(pred, wrist_path=path)

    def _governed(self, st) -> TrackPrediction:
        """Rows k, k + 1 after a stop: the plan's phase follows the tracker's but advances at most
        at ``resume_speed`` times the mean speed before the stop."""
        step = self.resume_speed * self._zdot_ref * self.dt_
        z0 = min(st.z_mean, self._z_plan + step)
        z = np.clip([z0, z0 + max(0.0, min(st.zdot_mean * self.dt_, step))], 0.0, 1.0)
        self._z_plan = z0
        mean = self.tracker_.predict_at(z, out_dims=list(ROBOT_DIMS))
        return TrackPrediction(steps=np.arange(2), t=np.arange(2) * self.dt_, z_mean=z, z_var=np.zeros(2),
                               mean=mean, var=np.full_like(mean, np.nan))

    def _finish(self, k: int, st, z0: float) -> Prediction | None:
        """A plan from the last plan's phase ``z0`` to 1, from row k on, at the mean phase speed of
        the movement before any stop or the mean training speed, whichever is faster."""
        rate = max(self.model_.mean_alpha, self._zdot_ref)
        n = int(math.ceil(max(0.0, 1.0 - z0) / (rate * self.dt_))) + 2
        z = np.clip(z0 + rate * self.dt_ * np.arange(n), 0.0, 1.0)
        mean = self.tracker_.predict_at(z, out_dims=list(ROBOT_DIMS))
        if not np.all(np.isfinite(mean[:, list(ROBOT_DIMS)])):
            return None
        tp = TrackPrediction(steps=np.arange(n), t=np.arange(n) * self.dt_, z_mean=z, z_var=np.zeros(n),
                             mean=mean, var=np.full_like(mean, np.nan))
        return self._prediction(k, tp, st, n_rows=k + n)

    def complete(self, plan):
        """The plan as it is: a tracker plan holds the rows it is used for (the command of a step
        beyond them is its last row)."""
        return plan
