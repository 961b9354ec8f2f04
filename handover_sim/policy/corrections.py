"""Corrections: small parts that change the robot's command near the handover, each with one step().

The ProMP gives the reach, its timing and the approach posture; its predicted handover pose is a
few centimetres off (the LOOCV metrics report by how much), which is more than the gripper
tolerates. The corrections close that gap from what the robot observes, as a practical handover
controller would. A policy holds a list of them; at every control step (before the gripper has
closed) the first one that acts sets the joint correction that is added to the plan's command.

Each ``step(ctx)`` takes a :class:`CorrectionContext` (plain arrays: the observation, the plan's
phase, the commands so far, the cup estimates) and returns the new accumulated joint correction
(7,) in rad, or None when it does not act at this step.

:class:`TouchReflex`
    An open finger touches the cup (which the human holds): at any phase, the command leaves the
    plan and backs off along the approach axis.
:class:`Waiting`
    From ``start_phase`` on, while the cup is outside the region where the demonstrations handed
    over (a person who stopped on the way), the gripper waits ``back`` behind where the plan put
    it, out of the hand's way.
:class:`TerminalCorrection`
    From ``start_phase`` on, the remaining error between the grasp site and the cup estimate is
    closed at up to ``speed`` by damped least squares on the grasp-site Jacobian (:class:`GraspServo`).
:class:`EarlyAlignment`
    Between ``start_phase`` and ``end_phase``, only the error across the approach axis to the
    predicted handover place is closed, so the gripper comes in lined up with the cup.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from handover_sim.geometry import so3_log

__all__ = [
    "CorrectionContext",
    "Correction",
    "GraspServo",
    "TouchReflex",
    "Waiting",
    "TerminalCorrection",
    "EarlyAlignment",
    "in_box",
    "default_corrections",
]


class CorrectionContext(NamedTuple):
    """What a correction sees at one control step.

    Attributes
    ----------
    obs : Observation
        The step's observation (grasp-site position, Jacobians, orientation, finger contacts).
    z : float
        The plan's posterior-mean phase at the commanded row.
    q_plan : ndarray, shape (7,)
        The plan's command for this step (start offset included), rad.
    q_last : ndarray, shape (7,)
        The previous command, rad.
    q_corr : ndarray, shape (7,)
        The joint correction accumulated so far, rad.
    dt : float
        Control period, s.
    cup : ndarray, shape (3,), or None
        Cup position estimated from the latest observed wrist rows, m.
    cup_ahead : ndarray, shape (3,), or None
        Where the cup will be at the handover (the newest observed wrist plus the displacement the
        predicted wrist path still has to go, plus the learned offset), m.
    cup_box : ndarray, shape (3, 2), or None
        Where the demonstrations handed over (per axis low, high), m; None: anywhere.
    grasp_rotation : ndarray, shape (3, 3), or None
        The demonstrations' grasp orientation to hold; None: position only.
    """

    obs: Any
    z: float
    q_plan: np.ndarray
    q_last: np.ndarray
    q_corr: np.ndarray
    dt: float
    cup: np.ndarray | None = None
    cup_ahead: np.ndarray | None = None
    cup_box: np.ndarray | None = None
    grasp_rotation: np.ndarray | None = None


@runtime_checkable
class Correction(Protocol):
    """A correction: ``reset()`` at the episode start, ``step(ctx)`` at every control step."""

    needs_wrist_path: bool

    def reset(self) -> None:
        """Forget the last episode."""

    def step(self, ctx: CorrectionContext) -> np.ndarray | None:
        """The new joint correction (7,), rad, or None if this part does not act now."""


def in_box(p: np.ndarray, box: np.ndarray | None) -> bool:
    """Whether a point (3,) lies in ``box`` (3, 2) (low, high per axis); True for box None."""
    return box is None or bool(np.all((p >= box[:, 0]) & (p <= box[:, 1])))


class GraspServo:
    """Damped least-squares steps of the grasp site, with joints at their limits left out.

    Parameters
    ----------
    joint_range : array_like, shape (7, 2)
        Arm joint ranges, rad (read from the robot's MJCF by the caller).
    limit_margin : float
        A joint within this of the end of its range (rad) that the step would push further is left
        out of the step.
    hold_orientation : bool
        Also turn the grasp site toward the goal orientation (when the context has one and the
        observation carries the orientation and rotational Jacobian). A position-only step moves
        the wrist joints first (the smallest joint motion) and turns the gripper away from the cup.
    angular_speed : float
        Largest orientation change per second, rad/s.
    rotation_weight : float
        Weight of the orientation error against the position error, m/rad.
    damping : float
        Damping of the least-squares solve, m^2.
    """

    def __init__(self, *, joint_range, limit_margin: float = 0.05, hold_orientation: bool = True,
                 angular_speed: float = 0.5, rotation_weight: float = 0.1, damping: float = 1e-4):
        self.joint_range = np.asarray(joint_range, dtype=float)
        self.limit_margin = float(limit_margin)
        self.hold_orientation = bool(hold_orientation)
        self.angular_speed = float(angular_speed)
        self.rotation_weight = float(rotation_weight)
        self.damping = float(damping)
        self._lo = self.joint_range[:, 0] + self.limit_margin
        self._hi = self.joint_range[:, 1] - self.limit_margin

    def joint_step(self, obs, err: np.ndarray, *, q_last: np.ndarray, dt: float,
                   grasp_rotation: np.ndarray | None = None) -> np.ndarray:
        """Joint step (7,), rad, that moves the grasp site by ``err`` (3,), m."""
        J = np.asarray(obs.grasp_jac, dtype=float)
        if self.hold_orientation and grasp_rotation is not None and obs.grasp_rot is not None \
                and obs.grasp_jac_rot is not None:
            w = so3_log(grasp_rotation @ np.asarray(obs.grasp_rot, dtype=float).T)  # world frame
            n = math.sqrt(float(w @ w))
            w_max = self.angular_speed * dt
            if n > w_max:
                w = w * (w_max / n)
            J = np.concatenate((J, self.rotation_weight * np.asarray(obs.grasp_jac_rot, dtype=float)))
            err = np.concatenate((err, self.rotation_weight * w))
        dq = self._dls(J, err)
        q_new = q_last + dq
        stuck = ((q_new < self._lo) & (dq < 0)) | ((q_new > self._hi) & (dq > 0))
        if stuck.any():  # leave joints at their limits out of the correction
            J = J.copy()
            J[:, stuck] = 0.0
            dq = self._dls(J, err)
        return dq

    def _dls(self, J: np.ndarray, err: np.ndarray) -> np.ndarray:
        """J^T (J J^T + damping I)^-1 err: the damped least-squares joint step."""
        A = J @ J.T
        A.flat[:: A.shape[0] + 1] += self.damping
        return J.T @ np.linalg.solve(A, err)


class _Part:
    """Shared hyperparameters: speed (m/s), approach axis, the correction's bound, the servo."""

    needs_wrist_path = False

    def __init__(self, *, servo: GraspServo, speed: float = 0.15,
                 axis: tuple[float, float, float] = (1.0, 0.0, 0.0), max_correction: float = 1.5):
        self.servo = servo
        self.speed = float(speed)
        ax = np.asarray(axis, dtype=float)
        self.axis = ax / np.linalg.norm(ax)
        self.max_correction = float(max_correction)

    def reset(self) -> None:
        pass

    def _move(self, ctx: CorrectionContext, err: np.ndarray) -> np.ndarray:
        dq = self.servo.joint_step(ctx.obs, err, q_last=ctx.q_last, dt=ctx.dt,
                                   grasp_rotation=ctx.grasp_rotation)
        return np.clip(ctx.q_corr + dq, -self.max_correction, self.max_correction)


class TouchReflex(_Part):
    """An open finger presses on the cup: move the grasp site back along the approach axis.

    Whatever the phase, the command stops following the plan and backs off from the last command
    at ``speed`` (m/s); the correction absorbs the difference to the plan, so the command stays
    continuous when the plan resumes. Parameters as :class:`TerminalCorrection`.
    """

    def step(self, ctx: CorrectionContext) -> np.ndarray | None:
        if not any(ctx.obs.fingers_on_cup):
            return None
        dq = self.servo.joint_step(ctx.obs, -self.speed * ctx.dt * self.axis, q_last=ctx.q_last,
                                   dt=ctx.dt, grasp_rotation=ctx.grasp_rotation)
        q = ctx.q_last + dq
        return np.clip(q - ctx.q_plan, -self.max_correction, self.max_correction)


class Waiting(_Part):
    """The cup is not where the demonstrations handed over: wait ``back`` behind the plan.

    Parameters
    ----------
    start_phase : float
        Predicted phase from which the part may act.
    back : float
        How far (m) the gripper backs off along -``axis``, at ``speed``, then waits.
    servo, speed, axis, max_correction
        As :class:`TerminalCorrection`.
    """

    def __init__(self, *, start_phase: float = 0.85, back: float = 0.06, **kwargs):
        super().__init__(**kwargs)
        self.start_phase = float(start_phase)
        self.back = float(back)

    def reset(self) -> None:
        self.waited_ = 0.0  # how far (m) the gripper has backed off so far

    def step(self, ctx: CorrectionContext) -> np.ndarray | None:
        if ctx.z < self.start_phase or ctx.cup is None or in_box(ctx.cup, ctx.cup_box):
            return None
        if self.waited_ < self.back:
            step = min(self.speed * ctx.dt, self.back - self.waited_)
            self.waited_ += step
            return self._move(ctx, -step * self.axis)
        return ctx.q_corr


class TerminalCorrection(_Part):
    """Near the handover, move the grasp site toward the observed cup (damped least squares).

    From the predicted phase ``start_phase`` on, the error (cup estimate - grasp site) is closed at
    most ``speed`` m/s; the joint correction accumulates on top of the ProMP plan (at most
    ``max_correction`` rad per joint). While the error across the approach axis is large, the
    target lies up to ``back`` behind the cup along ``axis`` (the robot-to-human direction), so the
    fingers slide around the cup instead of pushing it. A cup outside ``ctx.cup_box`` is left to
    :class:`Waiting`.

    Parameters
    ----------
    servo : GraspServo
    start_phase : float
        Predicted phase from which the correction acts.
    speed : float
        Largest grasp-site speed of the correction, m/s.
    axis : (float, float, float)
        Approach axis (world; normalised here).
    back : float
        Largest pre-grasp distance behind the cup, m.
    max_correction : float
        Bound of the accumulated correction per joint, rad.

    Attributes
    ----------
    start_error_ : float or None
        |cup - grasp site| (m) when the correction first acted in this episode.
    """

    def __init__(self, *, start_phase: float = 0.85, back: float = 0.06, **kwargs):
        super().__init__(**kwargs)
        self.start_phase = float(start_phase)
        self.back = float(back)

    def reset(self) -> None:
        self.start_error_ = None

    def step(self, ctx: CorrectionContext) -> np.ndarray | None:
        if ctx.z < self.start_phase:
            return None
        if ctx.cup is None:
            return ctx.q_corr
        if not in_box(ctx.cup, ctx.cup_box):
            return None
        ax = self.axis
        err = ctx.cup - np.asarray(ctx.obs.grasp_pos, dtype=float)
        lateral = err - (err @ ax) * ax
        if self.start_error_ is None:
            self.start_error_ = float(np.linalg.norm(err))
        err = err - min(self.back, 3.0 * float(np.linalg.norm(lateral))) * ax
        step_max = self.speed * ctx.dt
        n = float(np.linalg.norm(err))
        if n > step_max:
            err = err * (step_max / n)
        return self._move(ctx, err)


class EarlyAlignment(_Part):
    """Line the gripper up with where the cup will be, across the approach axis only.

    Between the predicted phases ``start_phase`` and ``end_phase`` the error across ``axis`` to
    ``ctx.cup_ahead`` is closed at up to ``speed`` (sideways moves do not push the cup). Other
    parameters as :class:`TerminalCorrection`.
    """

    needs_wrist_path = True

    def __init__(self, *, start_phase: float = 0.6, end_phase: float = 0.85, **kwargs):
        super().__init__(**kwargs)
        self.start_phase = float(start_phase)
        self.end_phase = float(end_phase)

    def step(self, ctx: CorrectionContext) -> np.ndarray | None:
        if not self.start_phase <= ctx.z < self.end_phase:
            return None
        cup = ctx.cup_ahead
        if cup is None or not in_box(cup, ctx.cup_box):
            return ctx.q_corr
        ax = self.axis
        err = cup - np.asarray(ctx.obs.grasp_pos, dtype=float)
        err = err - (err @ ax) * ax
        step_max = self.speed * ctx.dt
        n = float(np.linalg.norm(err))
        if n > step_max:
            err = err * (step_max / n)
        return self._move(ctx, err)


def default_corrections(*, joint_range, correct_phase: float = 0.85, align_phase: float = 0.6,
                        speed: float = 0.15, axis=(1.0, 0.0, 0.0), back: float = 0.06,
                        max_correction: float = 1.5, hold_orientation: bool = True,
                        angular_speed: float = 0.5, rotation_weight: float = 0.1) -> list:
    """The handover's corrections, in precedence order, sharing one :class:`GraspServo`.

    ``align_phase`` >= ``correct_phase`` leaves the early alignment out. Units as in the parts.
    """
    servo = GraspServo(joint_range=joint_range, hold_orientation=hold_orientation,
                       angular_speed=angular_speed, rotation_weight=rotation_weight)
    common = dict(servo=servo, speed=speed, axis=axis, max_correction=max_correction)
    parts = [TouchReflex(**common), Waiting(start_phase=correct_phase, back=back, **common),
             TerminalCorrection(start_phase=correct_phase, back=back, **common)]
    if align_phase < correct_phase:
        parts.append(EarlyAlignment(start_phase=align_phase, end_phase=correct_phase, **common))
    return parts
