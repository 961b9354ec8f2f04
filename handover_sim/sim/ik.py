"""Kinematics of the arm: a site's pose and Jacobian at any joints, IK by damped least squares, SO(3) log.

:class:`ArmKinematics` is the robot's own model of its kinematics (a private ``MjData``), for
controllers that run at the control rate. :func:`solve_site_ik` is a small, dependency-free
solver for tests and scripts (the robot teacher uses mink).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from handover_sim._fast import as_slice as _as_slice
from handover_sim.errors import ShapeError
from handover_sim.geometry import check_vector

__all__ = ["ArmKinematics", "IKResult", "rotation_log", "solve_site_ik"]


class IKResult(NamedTuple):
    """Result of :func:`solve_site_ik`: arm joints (7,), residual norm (m and rad mixed), iterations."""

    q: np.ndarray
    error: float
    iterations: int


class ArmKinematics:
    """Forward kinematics and Jacobian of a site of the arm at any joint vector.

    Works on a private ``MjData`` of the scene's model (the simulation state is not touched), as a
    real controller computes its kinematics from its own model. The other joints (human, cup,
    fingers) stay at the model's ``qpos0``; they do not move the arm's sites.

    Parameters
    ----------
    scene : HandoverScene
    site : str
        Site alias or name whose pose is computed.
    """

    def __init__(self, scene, site: str = "grasp"):
        self.model = scene.model
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:] = self.model.qpos0
        self.qpos_adr = np.asarray(scene.arm_qpos_adr)
        self.dof_adr = np.asarray(scene.arm_dof_adr)
        self.site = scene.site_id(site)
        self._jp = np.zeros((3, self.model.nv))
        self._jr = np.zeros((3, self.model.nv))
        # consecutive addresses (the arm's joints come first in the model) index by a slice
        self._qpos_idx = _as_slice(self.qpos_adr)
        self._dof_idx = _as_slice(self.dof_adr)
        self._xpos = self.data.site_xpos[self.site]  # views of the site's pose in the private data
        self._xmat = self.data.site_xmat[self.site]

    def pose(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(position (3,) m, orientation (3, 3), world) of the site at arm joints ``q`` (7,) rad."""
        d = self.data
        d.qpos[self._qpos_idx] = q
        mujoco.mj_kinematics(self.model, d)
        return self._xpos.copy(), self._xmat.reshape(3, 3).copy()

    def pose_jacobian(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(position (3,), orientation (3, 3), Jacobian (6, 7)) at joints ``q`` (7,): the Jacobian's
        first three rows are translational (m/rad), the last three rotational (world angular
        velocity per joint velocity)."""
        p, R = self.pose(q)
        mujoco.mj_comPos(self.model, self.data)
        mujoco.mj_jacSite(self.model, self.data, self._jp, self._jr, self.site)
        # column-major, as the stack of the two fancy-indexed blocks it replaces (the products
        # of the callers see the same layout and round the same)
        J = np.empty((6, self.dof_adr.shape[0]), order="F")
        J[:3] = self._jp[:, self._dof_idx]
        J[3:] = self._jr[:, self._dof_idx]
        return p, R, J


def rotation_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (axis times angle, rad), shape (3,), of a rotation matrix R (3, 3), by
    MuJoCo's quaternion routines (the simulator side's SO(3) log; the pure-numpy one for the
    control loop is :func:`handover_sim.geometry.so3_log`)."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    v = np.zeros(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


def _rot_err(R_target: np.ndarray, R: np.ndarray) -> np.ndarray:
    return rotation_log(R_target @ R.T)


def solve_site_ik(
    scene,
    p_target: np.ndarray,
    R_target: np.ndarray,
    q0: np.ndarray,
    *,
    site: str = "grasp",
    iters: int = 400,
    tol: float = 1e-7,
    damping: float = 1e-2,
    max_step: float = 0.1,
) -> IKResult:
    """Damped least-squares IK of a site pose over the 7 arm joints (joint limits by clipping).

    A small, dependency-free solver for tests and scripts (the robot teacher uses mink). Works on
    a scratch ``MjData``; ``scene.data`` is not changed.

    Parameters
    ----------
    scene : HandoverScene
    p_target : array (3,)
        Target site position (world, m).
    R_target : array (3, 3)
        Target site orientation (world; columns = site axes).
    q0 : array (7,)
        Initial arm joints (rad), e.g. :data:`GRASP_SEED_Q`.
    site : str
        Site alias or name.
    iters, tol : int, float
        Iteration cap and stopping norm of the 6-D error (position m, rotation rad).
    damping : float
        Levenberg-Marquardt damping lambda (the normal matrix gets lambda**2 I).
    max_step : float
        Largest joint change per iteration (rad).

    Returns
    -------
    IKResult
        ``error`` above ~1e-5 means the pose was not reached (limits or out of reach).
    """
    p_target = check_vector(p_target, 3, "p_target")
    R_target = np.array(R_target, dtype=float)
    if R_target.shape != (3, 3):
        raise ShapeError(f"R_target: expected shape (3, 3), got {R_target.shape}")
    q = check_vector(q0, 7, "q0")
    m = scene.model
    d = mujoco.MjData(m)
    d.qpos[:] = scene.data.qpos
    d.mocap_pos[:] = scene.data.mocap_pos
    d.mocap_quat[:] = scene.data.mocap_quat
    sid = scene.site_id(site)
    lo, hi = scene.joint_range[:, 0], scene.joint_range[:, 1]
    q = np.clip(q, lo, hi)
    jp, jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    err, k = np.inf, 0
    for k in range(1, iters + 1):
        d.qpos[scene.arm_qpos_adr] = q
        mujoco.mj_fwdPosition(m, d)
        e = np.r_[p_target - d.site_xpos[sid], _rot_err(R_target, d.site_xmat[sid].reshape(3, 3))]
        err = float(np.linalg.norm(e))
        if err < tol:
            break
        mujoco.mj_jacSite(m, d, jp, jr, sid)
        J = np.vstack([jp, jr])[:, scene.arm_dof_adr]
        dq = J.T @ np.linalg.solve(J @ J.T + damping**2 * np.eye(6), e)
        big = np.abs(dq).max()
        if big > max_step:
            dq *= max_step / big
        q = np.clip(q + dq, lo, hi)
    return IKResult(q, err, k)
