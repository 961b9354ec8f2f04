"""Executions: how a policy turns a row of its plan into a joint command.

A plan is a prediction of the interaction model; each control step the policy takes the next row
and asks its execution for the arm's joint command (7,) rad. Every plan starts where the robot is:
at the plan's start the execution records the offset between the robot's command and the plan's
row, and the policy fades that offset out (:class:`~handover_sim.policy.policy.PlanBlend` gives the
weight, 1 at the start, decaying to 0).

:class:`JointExecution` (the ``joint`` representation, the paper's)
    The predicted joints plus the faded joint offset.
:class:`TaskExecution` (the ``task`` representation)
    Damped least-squares differential IK on the robot's own kinematics, from the last command,
    toward the row's predicted grasp-site pose plus the faded pose offset, with the row's predicted
    joints (plus the faded joint offset) as a weak posture reference that resolves the arm's
    redundancy. A step that cannot follow the target is counted, never hidden
    (:attr:`TaskExecution.metrics`).

Both implement :class:`Execution`; :func:`execution_for` picks one by the model's representation.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from handover_sim._fast import clip, solve1
from handover_sim.errors import InvalidInputError
from handover_sim.geometry import so3_exp, so3_log
from handover_sim.policy.model import InteractionModel, check_representation

__all__ = ["Execution", "JointExecution", "TaskExecution", "execution_for", "IK_METRICS"]

#: the per-episode metrics of the differential IK (None for the joint execution)
IK_METRICS = ("ik_lag_steps", "ik_max_residual", "ik_limit_steps")


@runtime_checkable
class Execution(Protocol):
    """The interface of an execution (see the module docstring)."""

    name: str

    def reset(self, model: InteractionModel, *, joint_range: np.ndarray) -> None:
        """Start an episode with ``model`` and the arm's joint ranges (7, 2), rad."""

    def start(self, row: np.ndarray, q_from: np.ndarray) -> np.ndarray:
        """A plan starts at ``row`` (D,) with the robot commanded at ``q_from`` (7,): record the
        start offset; returns the joint offset (7,) rad."""

    def command(self, row: np.ndarray, weight: float, q_from: np.ndarray) -> np.ndarray:
        """The joint command (7,) for plan row ``row`` with the start offset weighted by ``weight``;
        ``q_from`` (7,) is the last command of the plan."""

    @property
    def metrics(self) -> dict:
        """Per-episode metrics (the keys of :data:`IK_METRICS`)."""


class JointExecution:
    """The predicted joints plus the faded start offset."""

    name = "joint"

    def reset(self, model: InteractionModel, *, joint_range: np.ndarray) -> None:
        self.offset_ = np.zeros(7)

    def start(self, row: np.ndarray, q_from: np.ndarray) -> np.ndarray:
        self.offset_ = q_from - row[3:10]
        return self.offset_

    def command(self, row: np.ndarray, weight: float, q_from: np.ndarray) -> np.ndarray:
        return row[3:10] + weight * self.offset_

    @property
    def metrics(self) -> dict:
        return {k: None for k in IK_METRICS}


class TaskExecution:
    """Follow the predicted grasp-site pose by damped least-squares differential IK.

    Per control step, ``iterations`` Gauss-Newton steps from the last command minimise
    ``|p_t - p(q)|^2 + w^2 |log(R_t R(q)^T)|^2 + posture_weight |q_post - q|^2 + damping |dq|^2``
    with ``w = orientation_weight``. A joint that a step would push past its range (``limit_margin``
    inside the MJCF's) is held and the step solved again without it.

    Parameters
    ----------
    kinematics : object, optional
        ``pose(q) -> (p (3,), R (3, 3))`` and ``pose_jacobian(q) -> (p, R, J (6, 7))`` of the grasp
        site; default :class:`handover_sim.sim.ik.ArmKinematics` of the handover scene.
    orientation_weight : float
        Weight (m/rad) of the orientation error against the position error (0.1: a 0.1 rad turn
        counts as 1 cm).
    posture_weight : float
        Pull (m^2/rad^2 per joint) toward the predicted approach posture; small against the pose
        rows (a 1 rad posture difference costs as 3 cm of position error), so it only resolves the
        redundancy.
    damping : float
        Damping (m^2) of the least-squares step near singularities.
    iterations : int
        Gauss-Newton iterations per control step.
    tolerance : float
        Grasp-site distance (m) from the target above which a step counts in ``ik_lag_steps``.
    limit_margin : float
        The joints are held this far (rad) inside their ranges.

    Attributes (per episode, :attr:`metrics`)
    -----------------------------------------
    ik_lag_steps : int
        Control steps whose grasp site after the step is more than ``tolerance`` from the target.
    ik_max_residual : float
        Largest such distance, m.
    ik_limit_steps : int
        Control steps in which a joint was held at its range.
    """

    name = "task"

    def __init__(self, *, kinematics=None, orientation_weight: float = 0.1, posture_weight: float = 1e-3,
                 damping: float = 1e-6, iterations: int = 2, tolerance: float = 0.005,
                 limit_margin: float = 0.05):
        if kinematics is None:
            from handover_sim.sim.ik import ArmKinematics
            from handover_sim.sim.scene import HandoverScene

            kinematics = ArmKinematics(HandoverScene())
        self.kinematics = kinematics
        self.orientation_weight = float(orientation_weight)
        self.posture_weight = float(posture_weight)
        self.damping = float(damping)
        self.iterations = int(iterations)
        self.tolerance = float(tolerance)
        self.limit_margin = float(limit_margin)
        if self.iterations < 1:
            raise InvalidInputError(f"iterations must be >= 1, got {iterations!r}")
        self.ik_lag_steps, self.ik_limit_steps, self.ik_max_residual = 0, 0, 0.0

    def reset(self, model: InteractionModel, *, joint_range: np.ndarray) -> None:
        if model.representation != "task":
            raise InvalidInputError("TaskExecution needs a model of the task representation, got "
                                    f"{model.representation!r}")
        self.model_ = model
        jr = np.asarray(joint_range, dtype=float)
        self.lo_, self.hi_ = jr[:, 0] + self.limit_margin, jr[:, 1] - self.limit_margin
        self.q_offset_ = np.zeros(7)
        self.p_offset_ = np.zeros(3)  # m, world
        self.w_offset_ = np.zeros(3)  # rotation vector, rad, world
        self.ik_lag_steps = 0
        self.ik_limit_steps = 0
        self.ik_max_residual = 0.0

    def start(self, row: np.ndarray, q_from: np.ndarray) -> np.ndarray:
        self.q_offset_ = q_from - row[3:10]
        p_pred, R_pred = self.model_.pose_of(row)
        p, R = self.kinematics.pose(q_from)
        self.p_offset_ = p - p_pred
        self.w_offset_ = so3_log(R @ R_pred.T)
        return self.q_offset_

    def target(self, row: np.ndarray, weight: float) -> tuple[np.ndarray, np.ndarray]:
        """The grasp-site target (position (3,), orientation (3, 3)) of ``row`` with the start offset
        weighted by ``weight``."""
        p_pred, R_pred = self.model_.pose_of(row)
        return p_pred + weight * self.p_offset_, so3_exp(weight * self.w_offset_) @ R_pred

    def command(self, row: np.ndarray, weight: float, q_from: np.ndarray) -> np.ndarray:
        q_post = row[3:10] + weight * self.q_offset_  # the posture reference
        p_t, R_t = self.target(row, weight)
        kin, w, lam = self.kinematics, self.orientation_weight, self.posture_weight
        lo, hi = self.lo_, self.hi_
        diag = self.damping + lam
        q = np.asarray(q_from, dtype=float).copy()
        limited = False
        for _ in range(self.iterations):
            p, R, J = kin.pose_jacobian(q)
            e = np.concatenate((p_t - p, w * so3_log(R_t @ R.T)))
            J[3:] *= w
            # the first solve has every joint free (the products with the all-true mask are the
            # identity and are left out); a second one holds the joints at their range
            A = J.T @ J
            A.flat[::8] += diag  # positive definite: a plain solve is safe
            dq = solve1(A, J.T @ e + lam * (q_post - q))
            q_new = q + dq
            stuck = ((q_new < lo) & (dq < 0)) | ((q_new > hi) & (dq > 0))
            if stuck.any():
                limited = True
                free = ~stuck
                Jf = J * free
                A = Jf.T @ Jf
                A.flat[::8] += diag
                dq = solve1(A, Jf.T @ e + lam * (q_post - q) * free) * free
            q = clip(q + dq, np.minimum(lo, q), np.maximum(hi, q))
        res = float(np.linalg.norm(p_t - kin.pose(q)[0]))
        self.ik_max_residual = max(self.ik_max_residual, res)
        self.ik_lag_steps += int(res > self.tolerance)
        self.ik_limit_steps += int(limited)
        return q

    @property
    def metrics(self) -> dict:
        return {"ik_lag_steps": int(self.ik_lag_steps), "ik_max_residual": float(self.ik_max_residual),
                "ik_limit_steps": int(self.ik_limit_steps)}


def execution_for(representation: str, *, kinematics=None) -> Execution:
    """The execution of ``representation`` (one of ``REPRESENTATIONS``); ``kinematics`` as
    :class:`TaskExecution`'s (ignored by the joint execution)."""
    if check_representation(representation) == "joint":
        return JointExecution()
    return TaskExecution(kinematics=kinematics)
