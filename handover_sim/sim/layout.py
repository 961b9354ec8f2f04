"""The scene's fixed numbers: where the MJCF files live, the arm's named configurations, the robot's
mount, the control period, and the pose of the cup in the person's hand (world frame, z up, m).
`handover_sim.sim.scene` re-exports all of them."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import mujoco
import numpy as np

__all__ = ["ASSETS_DIR", "ARM_JOINTS", "HOME_Q", "GRASP_SEED_Q", "ROBOT_BASE_WORLD", "CONTROL_DT", "Pose",
           "CUP_OFFSET_IN_WRIST"]

#: Directory of the MJCF files.
ASSETS_DIR = Path(__file__).resolve().parent / "assets"

#: Arm joint names as in ``assets/iiwa14.xml`` (compiled names carry the prefix ``iiwa14/``).
ARM_JOINTS: tuple[str, ...] = tuple(f"joint{i}" for i in range(1, 8))

#: The ``home`` configuration (rad), from ``specs/arm.md``.
HOME_Q = np.array([0.0, 0.785398, 0.0, -1.5708, 0.0, 0.0, 0.0])
HOME_Q.setflags(write=False)

#: A configuration with the grasp site in the grasp orientation (approach +x, jaws along y),
#: at about (0.82, 0, 1.12) world: a good IK seed for handover places.
GRASP_SEED_Q = np.array([0.0, 0.785398, 0.0, -1.5708, 0.0, -0.785398, 0.0])
GRASP_SEED_Q.setflags(write=False)

#: Robot base frame in the world (m).
ROBOT_BASE_WORLD = np.array([0.0, 0.0, 0.75])
ROBOT_BASE_WORLD.setflags(write=False)

#: Control period (s).
CONTROL_DT = 0.01

# Offset of the cup's centre (and of its grasp site) from the wrist, in the wrist frame (which is
# aligned with the world): the hand grips the cup on its +x side, the robot comes from -x.
_CUP_POS_IN_WRIST = np.array([-0.105, 0.0, 0.0])
# cup_grasp frame in the cup frame: x = down, y = +y (finger travel), z = +x (approach), see cup.xml.
_CUP_GRASP_MAT_IN_CUP = np.array([[0.0, 0.0, -1.0], [0.0, 1.0, 0.0], [1.0, 0.0, 0.0]]).T


class Pose(NamedTuple):
    """A rigid pose: position (3,) in m and rotation matrix (3, 3) (columns = frame axes)."""

    pos: np.ndarray
    mat: np.ndarray

    @property
    def quat(self) -> np.ndarray:
        """(4,) unit quaternion w, x, y, z of :attr:`mat`."""
        q = np.zeros(4)
        mujoco.mju_mat2Quat(q, np.ascontiguousarray(self.mat).ravel())
        return q

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Transform points (..., 3) from this frame to the parent frame."""
        return np.asarray(p) @ self.mat.T + self.pos


def _frozen(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


#: Pose of ``cup_grasp`` (and of the cup's centre) in the wrist frame while the hand holds the cup.
CUP_OFFSET_IN_WRIST = Pose(_frozen(_CUP_POS_IN_WRIST), _frozen(_CUP_GRASP_MAT_IN_CUP))
