"""Joint-trajectory tracking and gripper commands for the arm's position servos.

:class:`JointTrajectoryController` turns desired joint positions (one target per control step, or
a whole ``(T, 7)`` trajectory sampled at the control step) into servo targets that never move
faster than the joint velocity limits and never leave the joint range: the command is rate
limited, ``q_cmd[k] = q_cmd[k-1] + clip(q_des[k] - q_cmd[k-1], -v_max dt, v_max dt)``, so a jump
in the desired trajectory becomes a ramp. It counts how often the limit clipped the command. The
gripper command (0 open .. 1 closed) is rate limited in the same way (``gripper_rate`` per second).

Knows nothing of ProMPs or of the scene object: it takes the scene's limits as arrays, or
:meth:`JointTrajectoryController.from_scene` reads them from anything with ``joint_range``,
``velocity_limits`` and ``control_dt``.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from handover_sim._fast import clip
from handover_sim.errors import InvalidInputError, ShapeError

__all__ = ["JointTrajectoryController", "Command"]


class Command(NamedTuple):
    """One control step's output."""

    q: np.ndarray  #: servo targets, shape (n,)
    gripper: float  #: gripper command in [0, 1]
    clipped: bool  #: whether the velocity limit changed the joint command this step


class JointTrajectoryController:
    """Rate- and range-limited joint position commands.

    Parameters
    ----------
    joint_range : array_like, shape (n, 2)
        Lower and upper joint positions (rad).
    velocity_limits : array_like, shape (n,)
        Largest joint speed (rad/s), > 0.
    control_dt : float
        Control period (s), > 0.
    velocity_scale : float
        Fraction of the velocity limits the command may use, in (0, 1] (head room for the servo's
        tracking overshoot).
    range_margin : float
        Distance (rad) the command keeps from the joint range ends, >= 0.
    gripper_rate : float
        Largest change of the gripper command per second (1/s), > 0; 1 / gripper_rate is the
        time to close fully.

    Attributes
    ----------
    q_cmd_ : ndarray, shape (n,)
        The last joint command (after :meth:`reset`).
    gripper_cmd_ : float
        The last gripper command.
    n_clipped_ : int
        Number of control steps in which the velocity limit clipped the joint command.
    """

    def __init__(self, *, joint_range: Any, velocity_limits: Any, control_dt: float,
                 velocity_scale: float = 0.95, range_margin: float = 0.01,
                 gripper_rate: float = 4.0):
        jr = np.array(joint_range, dtype=float)
        if jr.ndim != 2 or jr.shape[1] != 2:
            raise ShapeError(f"joint_range must have shape (n, 2), got {jr.shape}")
        vl = np.array(velocity_limits, dtype=float)
        if vl.shape != (jr.shape[0],):
            raise ShapeError(f"velocity_limits must have shape ({jr.shape[0]},), got {vl.shape}")
        if not (np.all(np.isfinite(jr)) and np.all(jr[:, 0] < jr[:, 1])):
            raise InvalidInputError(f"joint_range must be finite with low < high, got {jr.tolist()}")
        if not (np.all(np.isfinite(vl)) and np.all(vl > 0)):
            raise InvalidInputError(f"velocity_limits must be positive, got {vl.tolist()}")
        dt = float(control_dt)
        if not np.isfinite(dt) or dt <= 0:
            raise InvalidInputError(f"control_dt must be a positive number of seconds, got {control_dt!r}")
        if not 0 < velocity_scale <= 1:
            raise InvalidInputError(f"velocity_scale must be in (0, 1], got {velocity_scale!r}")
        if not (0 <= range_margin and np.all(2 * range_margin < jr[:, 1] - jr[:, 0])):
            raise InvalidInputError(f"range_margin must be >= 0 and leave a range, got {range_margin!r}")
        if not (np.isfinite(gripper_rate) and gripper_rate > 0):
            raise InvalidInputError(f"gripper_rate must be > 0 per second, got {gripper_rate!r}")
        self.joint_range = jr
        self.velocity_limits = vl
        self.control_dt = dt
        self.velocity_scale = float(velocity_scale)
        self.range_margin = float(range_margin)
        self.gripper_rate = float(gripper_rate)
        self._lo = jr[:, 0] + range_margin
        self._hi = jr[:, 1] - range_margin
        self._step = vl * velocity_scale * dt
        self._neg_step = -self._step
        self.q_cmd_: np.ndarray | None = None
        self.gripper_cmd_ = 0.0
        self.n_clipped_ = 0

    @classmethod
    def from_scene(cls, scene: Any, **kwargs: Any) -> JointTrajectoryController:
        """A controller with the limits of ``scene`` (``joint_range``, ``velocity_limits``,
        ``control_dt``); further keyword arguments go to the constructor."""
        return cls(joint_range=scene.joint_range, velocity_limits=scene.velocity_limits,
                   control_dt=scene.control_dt, **kwargs)

    @property
    def n_joints(self) -> int:
        """Number of joints n."""
        return self.joint_range.shape[0]

    def _q(self, name: str, q: Any) -> np.ndarray:
        a = np.asarray(q, dtype=float)
        if a.shape == self._step.shape and math.isfinite(float(a.sum())):  # the common case, one test
            return a
        if a.shape != (self.n_joints,):
            raise ShapeError(f"{name} must have shape ({self.n_joints},), got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise InvalidInputError(f"{name} must be finite, got {a.tolist()}")
        return a

    def reset(self, q0: Any, gripper: float = 0.0) -> None:
        """Start from the measured joint positions ``q0`` (shape (n,)) and gripper command."""
        self.q_cmd_ = np.clip(self._q("q0", q0), self._lo, self._hi)
        self.gripper_cmd_ = float(np.clip(gripper, 0.0, 1.0))
        self.n_clipped_ = 0

    def step(self, q_desired: Any, gripper: float | None = None) -> Command:
        """One control step toward ``q_desired`` (shape (n,)) and the gripper command ``gripper``
        (None keeps the last one). Returns the :class:`Command` to send to the servos."""
        if self.q_cmd_ is None:
            raise InvalidInputError("call reset(q0) before step()")
        q_des = clip(self._q("q_desired", q_desired), self._lo, self._hi)
        dq = q_des - self.q_cmd_
        dq_lim = clip(dq, self._neg_step, self._step)
        clipped = bool(np.any(np.abs(dq - dq_lim) > 1e-12))
        self.n_clipped_ += clipped
        self.q_cmd_ = self.q_cmd_ + dq_lim
        if gripper is not None:
            g = float(gripper)
            if not np.isfinite(g):
                raise InvalidInputError(f"gripper command must be finite, got {gripper!r}")
            g = min(max(g, 0.0), 1.0)
            dg = self.gripper_rate * self.control_dt
            self.gripper_cmd_ += min(max(g - self.gripper_cmd_, -dg), dg)
        return Command(self.q_cmd_.copy(), self.gripper_cmd_, clipped)

    def track(self, q_traj: Any, gripper: Any = None, *, q0: Any = None,
              gripper0: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """Commands for a whole trajectory sampled at ``control_dt``.

        Parameters
        ----------
        q_traj : array_like, shape (T, n)
            Desired joint positions, row k at time k * control_dt. NaN is not allowed.
        gripper : array_like, shape (T,), optional
            Desired gripper commands; None keeps ``gripper0``.
        q0 : array_like, shape (n,), optional
            Start of the command; default the first row of ``q_traj``.
        gripper0 : float
            Start gripper command.

        Returns
        -------
        q_cmd : ndarray, shape (T, n)
        gripper_cmd : ndarray, shape (T,)
        """
        q = np.asarray(q_traj, dtype=float)
        if q.ndim != 2 or q.shape[1] != self.n_joints:
            raise ShapeError(f"q_traj must have shape (T, {self.n_joints}), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InvalidInputError("q_traj must be finite (no NaN)")
        g = None
        if gripper is not None:
            g = np.asarray(gripper, dtype=float)
            if g.shape != (q.shape[0],):
                raise ShapeError(f"gripper must have shape ({q.shape[0]},), got {g.shape}")
        self.reset(q[0] if q0 is None else q0, gripper0)
        out_q = np.empty_like(q)
        out_g = np.empty(q.shape[0])
        for k in range(q.shape[0]):
            c = self.step(q[k], None if g is None else g[k])
            out_q[k], out_g[k] = c.q, c.gripper
        return out_q, out_g
