"""A handover policy: a phase estimator, an execution, a list of corrections, and :func:`make_policy`.

The execution (:mod:`handover_sim.policy.execution`) turns a plan row into a joint command: the
predicted joints (``joint`` representation) or differential IK toward the predicted grasp-site
pose (``task``).

Every plan starts where the robot is: the commanded trajectory is the prediction plus the offset
(last command - prediction now), faded out by a minimum-jerk profile over ``blend_fraction`` of
the predicted time to go (at least ``min_blend``); a re-plan's offset decays exponentially (time
constant ``replan_tau``) instead. A start or re-plan never makes the command jump, and the robot
still converges onto the prediction. (Conditioning the robot DoFs on the robot's state instead
would tell the ProMP "this is a demo in which the robot has not moved yet", which no demonstration
shows, and distorts the predicted handover pose.)

The gripper closes when the predicted phase has reached the handover and the grasp site is near
the cup as estimated from the observed wrist (:class:`GripperRule`). After the human lets go, the
robot carries the cup back toward its home posture (:class:`Carry`). A movement the phase
estimator declines leaves the robot at home.
"""

from __future__ import annotations

import functools
from typing import Sequence

import numpy as np

from handover_sim._fast import clip
from handover_sim._rng import check_random_state
from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.geometry import minimum_jerk_scalar
from handover_sim.policy.corrections import CorrectionContext, default_corrections
from handover_sim.policy.execution import Execution, execution_for
from handover_sim.policy.model import InteractionModel
from handover_sim.policy.phase import Continuous, FixedPhase, PhaseEstimator, PlanOnce, TimeAligned
from handover_sim.policy.tracking import Tracking
from handover_sim.policy.wrist import WristHistory
from handover_sim.sim.task import Action, Observation

__all__ = ["POLICY_NAMES", "PlanBlend", "GripperRule", "Carry", "HandoverPolicy", "make_policy",
           "arm_joint_range"]

POLICY_NAMES = ("online-paper", "online-continuous", "time-aligned", "fixed-phase", "online-tracker")


@functools.lru_cache(maxsize=1)
def arm_joint_range() -> np.ndarray:
    """The robot arm's joint ranges (7, 2), rad, as the scene's MJCF defines them."""
    from handover_sim.sim.scene import HandoverScene

    r = HandoverScene().joint_range.copy()
    r.setflags(write=False)
    return r


class PlanBlend:
    """How a new plan takes over from the current command.

    Parameters
    ----------
    min_blend : float
        Shortest fade of a first plan's start offset, s.
    blend_fraction : float
        The first plan's offset fades out by minimum jerk over this fraction of its predicted time
        to go (at least ``min_blend``).
    replan_tau : float
        Time constant of the exponential decay of a re-plan's offset, s (restarting the
        minimum-jerk fade at every step would never let the offset decay).
    """

    def __init__(self, *, min_blend: float = 0.5, blend_fraction: float = 0.8, replan_tau: float = 0.2):
        self.min_blend = float(min_blend)
        self.blend_fraction = float(blend_fraction)
        self.replan_tau = float(replan_tau)

    def start(self, *, t: float, duration: float, offset: np.ndarray, replan: bool) -> None:
        """A plan begins at time ``t`` (s) with the joint start offset (7,) rad (kept for reading;
        the execution holds the offsets it fades); it predicts the handover at ``duration`` s."""
        self.offset_ = offset
        self.t0_ = t
        self.t1_ = t + max(self.min_blend, self.blend_fraction * (duration - t))
        self.replan_ = bool(replan)

    def weight(self, t: float) -> float:
        """Weight of the start offset at time t: 1 at the plan's start, decaying to 0."""
        if self.replan_:
            return float(np.exp(-(t - self.t0_) / self.replan_tau))
        s = float(np.clip((t - self.t0_) / (self.t1_ - self.t0_), 0.0, 1.0))
        return 1.0 - minimum_jerk_scalar(s)


class GripperRule:
    """Close once the posterior-mean phase is >= ``close_phase`` and the grasp site is within
    ``close_tol`` (m) of the cup estimate."""

    def __init__(self, *, close_phase: float = 0.99, close_tol: float = 0.02):
        self.close_phase = float(close_phase)
        self.close_tol = float(close_tol)

    def ready(self, z: float, grasp_pos: np.ndarray, cup: np.ndarray | None) -> bool:
        """Whether to close at phase ``z`` with the grasp site at ``grasp_pos`` (3,), cup at ``cup``."""
        if z < self.close_phase:
            return False
        return cup is not None and float(np.linalg.norm(grasp_pos - cup)) <= self.close_tol


class Carry:
    """After the release: hold ``hold_after_release`` s, then carry the cup back to the home posture
    in ``retreat_time`` s (minimum jerk)."""

    def __init__(self, *, hold_after_release: float = 0.3, retreat_time: float = 2.0):
        self.hold_after_release = float(hold_after_release)
        self.retreat_time = float(retreat_time)

    def reset(self) -> None:
        self.t_release_ = None
        self.q_release_ = None

    def step(self, t: float, q_last: np.ndarray, q_home: np.ndarray) -> np.ndarray:
        """The command (7,) at time ``t`` s, given the last command and the home posture."""
        if self.t_release_ is None:
            self.t_release_ = t
            self.q_release_ = q_last.copy()
        s = (t - self.t_release_ - self.hold_after_release) / self.retreat_time
        s = minimum_jerk_scalar(float(np.clip(s, 0.0, 1.0)))
        return self.q_release_ + s * (q_home - self.q_release_)


class HandoverPolicy:
    """A ProMP handover policy (implements :class:`handover_sim.sim.episode.Policy`).

    Parameters
    ----------
    model : InteractionModel
    phase : PhaseEstimator
        Decides when and with which phase to plan.
    corrections : sequence of Correction
        In precedence order: at each step before the gripper closes, the first that acts sets the
        joint correction added to the plan.
    execution : Execution, optional
        Turns a plan row into a joint command; default the one of ``model.representation``
        (:func:`~handover_sim.policy.execution.execution_for`).
    gripper : GripperRule, optional
    blend : PlanBlend, optional
    carry : Carry, optional
    joint_range : array_like (7, 2), optional
        Joint ranges (rad); the command stays 0.01 rad inside them. Default: the scene's MJCF.
    cup_window : int
        Observed rows averaged for the cup estimate.
    rng : int or Generator
        Seed of the phase samples; every ``reset`` starts from it again.
    name : str, optional
        Default: the phase estimator's name.

    Attributes (after ``reset``; per episode)
    ----------------------------------------
    plan_ : Prediction or None
        The plan followed now.
    n_plans_ : int
        Plans accepted so far.
    history_ : list of (t, phase samples (S,), weights (S,))
        Per accepted plan.
    """

    def __init__(self, model: InteractionModel, phase: PhaseEstimator, corrections: Sequence = (), *,
                 execution: Execution | None = None, gripper: GripperRule | None = None,
                 blend: PlanBlend | None = None,
                 carry: Carry | None = None, joint_range=None, cup_window: int = 10,
                 rng: int | np.random.Generator = 0, name: str | None = None):
        if not isinstance(phase, PhaseEstimator):
            raise InvalidInputError(f"phase must be a PhaseEstimator, got {type(phase).__name__}")
        self.model = model
        self.phase = phase
        self.corrections = tuple(corrections)
        self.execution = execution_for(model.representation) if execution is None else execution
        if not isinstance(self.execution, Execution):
            raise InvalidInputError(f"execution must be an Execution, got {type(self.execution).__name__}")
        self.gripper = GripperRule() if gripper is None else gripper
        self.blend = PlanBlend() if blend is None else blend
        self.carry = Carry() if carry is None else carry
        self.joint_range = arm_joint_range() if joint_range is None else np.asarray(joint_range, dtype=float)
        self.cup_window = int(cup_window)
        self.rng = rng
        self.name = phase.name if name is None else str(name)

    # --- Policy protocol ------------------------------------------------------------------
    def reset(self, *, q0: np.ndarray, dt: float) -> None:
        if abs(dt - self.model.dt) > 1e-12:
            raise InvalidInputError(f"control dt {dt} s differs from the model's dt {self.model.dt} s")
        self.q0_ = np.array(q0, dtype=float)
        self.dt_ = float(dt)
        self.q_last_ = self.q0_.copy()
        self.q_corr_ = np.zeros_like(self.q0_)
        self._q_lo = self.joint_range[:, 0] + 0.01  # the command's bounds
        self._q_hi = self.joint_range[:, 1] - 0.01
        self.wrist_ = WristHistory()
        self.plan_ = None
        self.wrist_path_ = None  # (T, 3) predicted wrist path (m), from the last plan that has it
        self.closed_ = False
        self.holding_ = False
        self.n_plans_ = 0
        self.history_: list[tuple[float, np.ndarray, np.ndarray]] = []
        self.phase.reset(self.model, dt=self.dt_, rng=check_random_state(self.rng),
                         wrist_path=any(getattr(c, "needs_wrist_path", False) for c in self.corrections))
        for c in self.corrections:
            c.reset()
        self.execution.reset(self.model, joint_range=self.joint_range)
        self.carry.reset()

    @property
    def declined(self) -> bool:
        return self.phase.declined

    @property
    def decision(self) -> dict | None:
        """The phase estimator's decision record (see :class:`PhaseEstimator`)."""
        return self.phase.decision

    @property
    def correction_start_error(self) -> float | None:
        """|cup - grasp site| (m) when the terminal correction began, or None."""
        for c in self.corrections:
            e = getattr(c, "start_error_", None)
            if e is not None:
                return e
        return None

    @property
    def execution_metrics(self) -> dict:
        """The execution's per-episode metrics (``IK_METRICS``; None for the joint execution)."""
        return self.execution.metrics

    def full_plan(self):
        """The current plan with all its rows, or None before the first plan."""
        return self.phase.complete(self.plan_)

    def act(self, obs: Observation) -> Action:
        self.wrist_.append(np.asarray(obs.wrist, dtype=float))
        if obs.cup_released:
            self.q_last_ = self.carry.step(obs.t, self.q_last_, self.q0_)
            return Action(q_target=self.q_last_.copy(), gripper=1.0)
        self.holding_ = False
        if not self.declined and not self.closed_:
            self._update_plan(obs)
        if self.plan_ is None or self.declined:
            q = self.q0_
        elif self.holding_:
            q = self.q_last_  # the phase estimator sees the person stand still: wait in place
        elif self.closed_:
            q = self.q_last_  # hold where the gripper closed
        else:
            plan = self.plan_
            k = min(obs.step + 1, plan.mean.shape[0] - 1)
            q = self.execution.command(plan.mean[k], self.blend.weight(obs.t + self.dt_),
                                       self.q_last_ - self.q_corr_)
            z = plan.z_mean[k]
            cup = None
            if self.corrections and not self.closed_:
                cup = self._cup()
                ctx = CorrectionContext(
                    obs=obs, z=z, q_plan=q, q_last=self.q_last_, q_corr=self.q_corr_, dt=self.dt_,
                    cup=cup, cup_ahead=self._cup_ahead(obs.step), cup_box=self.model.cup_box,
                    grasp_rotation=self.model.grasp_rotation)
                for c in self.corrections:
                    q_corr = c.step(ctx)
                    if q_corr is not None:
                        self.q_corr_ = q_corr
                        break
            q = q + self.q_corr_
            if not self.closed_ and z >= self.gripper.close_phase:
                if cup is None:
                    cup = self._cup()
                self.closed_ = self.gripper.ready(z, obs.grasp_pos, cup)
            if self.closed_:
                q = self.q_last_  # hold where the gripper closed
        # a plan may leave the joint range (the controller would clip it); keep the command, and
        # so the corrections' reference, feasible
        self.q_last_ = clip(np.asarray(q, dtype=float), self._q_lo, self._q_hi)
        return Action(q_target=self.q_last_.copy(), gripper=1.0 if self.closed_ else 0.0)

    # --- pieces ---------------------------------------------------------------------------
    def _update_plan(self, obs: Observation) -> None:
        upd = self.phase.update(obs, self.wrist_)
        self.holding_ = bool(upd.hold) and self.plan_ is not None
        if upd.wrist_path is not None:
            self.wrist_path_ = upd.wrist_path
        if upd.prediction is not None:
            self._accept(obs, upd.prediction)
        if upd.final and self.plan_ is not None:
            self.plan_ = self.phase.complete(self.plan_)

    def _accept(self, obs: Observation, pred) -> None:
        # start from the robot's command: the plan is offset by (last command without the
        # correction, which is added separately - plan now)
        k = min(obs.step, pred.mean.shape[0] - 1)
        offset = self.execution.start(pred.mean[k], self.q_last_ - self.q_corr_)
        if np.all(np.isfinite(pred.mean[:, :3])):  # plans of the robot DoFs only keep the last one
            self.wrist_path_ = pred.mean[:, :3].copy()
        self.blend.start(t=obs.t, duration=pred.duration, offset=offset, replan=self.plan_ is not None)
        self.plan_ = pred
        self.n_plans_ += 1
        self.history_.append((obs.t, pred.phase_samples[:, 0].copy(), pred.weights.copy()))

    def _cup(self) -> np.ndarray | None:
        return self.wrist_.cup_estimate(self.model.cup_offset, window=self.cup_window)

    def _cup_ahead(self, step: int) -> np.ndarray | None:
        """The newest observed wrist plus the displacement the predicted wrist path still has to go
        from ``step`` to its end, plus the learned offset (the observation corrects the
        prediction's offset; the prediction, how far the person still moves)."""
        y = self.wrist_.latest()
        if self.wrist_path_ is None or y is None:
            return None
        path = self.wrist_path_
        return y + (path[-1] - path[min(step, path.shape[0] - 1)]) + self.model.cup_offset


def make_policy(name: str, model: InteractionModel, *, alpha_true: float | None = None,
                rng: int | np.random.Generator = 0, observe_distance: float = 0.5,
                n_samples: int | None = None, refine: int = 4, terminal_correction: bool = True,
                joint_range=None, kinematics=None) -> HandoverPolicy:
    """A policy by name (one of :data:`POLICY_NAMES`) with the handover's default parts.

    Parameters
    ----------
    name : str
    model : InteractionModel
    alpha_true : float, optional
        The test movement's true phase (1/s); needed by "time-aligned".
    rng : int or Generator
        Seed of the phase samples.
    observe_distance : float
        Wrist displacement (m) of the decision (where plan-once estimators plan).
    n_samples : int, optional
        Phase samples; default the estimator's (15 plan-once, 20 continuous); for
        "online-tracker" the tracker's particle count (default 32).
    refine : int
        Rounds of importance resampling of the phase (0: the paper's prior samples).
    terminal_correction : bool
        Use the corrections (:func:`default_corrections`); False runs the pure ProMP.
    joint_range : array_like (7, 2), optional
        Arm joint ranges (rad); default the scene's MJCF.
    kinematics : object, optional
        The grasp site's kinematics for the task representation's differential IK (see
        :class:`~handover_sim.policy.execution.TaskExecution`); default the scene's.

    The execution follows ``model.representation``: the predicted joints, or the predicted grasp
    pose by differential IK.
    """
    kw = dict(observe_distance=observe_distance, refine=refine)
    if n_samples is not None:
        kw["n_samples"] = n_samples
    if name == "online-paper":
        phase = PlanOnce(**kw)
    elif name == "online-continuous":
        phase = Continuous(**kw)
    elif name == "time-aligned":
        if alpha_true is None:
            raise InvalidInputError("the time-aligned oracle needs alpha_true (1 / true duration)")
        phase = TimeAligned(alpha_true=alpha_true, **kw)
    elif name == "fixed-phase":
        phase = FixedPhase(**kw)
    elif name == "online-tracker":
        phase = Tracking(observe_distance=observe_distance, refine=refine,
                         **({} if n_samples is None else {"n_particles": n_samples}))
    else:
        raise UnknownNameError("policy", name, POLICY_NAMES)
    jr = arm_joint_range() if joint_range is None else np.asarray(joint_range, dtype=float)
    corrections = default_corrections(joint_range=jr) if terminal_correction else ()
    execution = execution_for(model.representation, kinematics=kinematics)
    return HandoverPolicy(model, phase, corrections, execution=execution, joint_range=jr, rng=rng, name=name)
