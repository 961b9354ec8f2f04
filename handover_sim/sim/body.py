"""The scripted person's body posed from its wrist: the torso steps and crouches to keep the wrist
in reach, and a two-link arm (limb lengths read from ``assets/human.xml``) reaches it.
`handover_sim.sim.scene` re-exports `WRIST_START`, `HumanPose` and `human_pose`."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from typing import NamedTuple

import mujoco
import numpy as np

from handover_sim.errors import ModelElementError
from handover_sim.geometry import check_vector
from handover_sim.sim.layout import ASSETS_DIR

__all__ = ["WRIST_START", "HumanPose", "human_pose"]


def _body_element(name: str) -> ET.Element:
    body = ET.parse(ASSETS_DIR / "human.xml").getroot().find(f".//body[@name='{name}']")
    if body is None:
        raise ModelElementError("body", f"human/{name}")
    return body


def _capsule_length(body: str) -> float:
    """Length (m) between the end points of the first capsule of a body of human.xml."""
    geom = _body_element(body).find("geom[@type='capsule']")
    if geom is None or geom.get("fromto") is None:
        raise ModelElementError("geom", f"human/{body} capsule", "is missing or has no fromto")
    a = np.array(geom.get("fromto").split(), dtype=float)
    return float(np.linalg.norm(a[3:] - a[:3]))


#: The human's wrist at reset (world, m): the wrist body's position in human.xml. (Scripted
#: motions start elsewhere, :data:`handover_sim.sim.human.DEFAULT_START`; an episode moves the wrist
#: to its motion's start.)
WRIST_START = np.array(_body_element("wrist").get("pos").split(), dtype=float)
WRIST_START.setflags(write=False)


# The human (human.xml): right shoulder in the torso frame, limb lengths, reach policy.
_SHOULDER_IN_TORSO = np.array([0.0, 0.2, 1.40])
_UPPER_ARM = _capsule_length("upper_arm")  # m, from human.xml
_FOREARM = _capsule_length("forearm")
_TORSO_Y_OFFSET = -0.25  # torso y = wrist y - 0.25 (shoulder 5 cm inside the wrist)
_REACH_TARGET = 0.50  # preferred shoulder-wrist distance (m); the torso steps to keep it
_REACH_MAX = 0.55  # beyond this the person crouches (torso lowered)
_TORSO_MIN_AHEAD = 0.25  # the torso stays at least this far behind the wrist in x (m)
_ELBOW_POLE = np.array([0.0, 0.4, -1.0]) / np.linalg.norm([0.0, 0.4, -1.0])  # elbow down and out


class HumanPose(NamedTuple):
    """Positions (world, m) and quaternions (w x y z) of the human's mocap bodies for one wrist point."""

    torso_pos: np.ndarray
    shoulder: np.ndarray
    elbow: np.ndarray
    wrist: np.ndarray
    upper_arm_pos: np.ndarray
    upper_arm_quat: np.ndarray
    forearm_pos: np.ndarray
    forearm_quat: np.ndarray


def _quat_z_to(v: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_quatZ2Vec(q, np.asarray(v, dtype=float))
    return q


def human_pose(p_wrist_world: np.ndarray) -> HumanPose:
    """Place the person for a wrist position: torso steps, then a 2-link arm solution.

    The torso keeps its y at ``wrist_y - 0.25`` and stands behind the wrist (+x) so that the
    shoulder-wrist distance is 0.50 m where possible (at least 0.25 m ahead in x); if that is
    still too far (a low wrist) the torso is lowered. The elbow is solved by the law of cosines
    (upper arm 0.30 m, forearm 0.27 m) in the plane that contains the pole direction (down and
    to the person's right).

    Parameters
    ----------
    p_wrist_world : array (3,)
        Wrist position (world, m).

    Returns
    -------
    HumanPose
    """
    w = check_vector(p_wrist_world, 3, "p_wrist_world")
    sh_h = _SHOULDER_IN_TORSO[2]
    dy = -_TORSO_Y_OFFSET - _SHOULDER_IN_TORSO[1]  # wrist y - shoulder y
    dz = sh_h - w[2]
    h2 = _REACH_TARGET**2 - dz**2 - dy**2
    h = max(np.sqrt(h2) if h2 > 0 else 0.0, _TORSO_MIN_AHEAD)
    # crouch if the shoulder is still out of comfortable reach
    drop = 0.0
    v2 = _REACH_MAX**2 - h**2 - dy**2
    if dz > 0 and dz**2 > v2:
        drop = dz - np.sqrt(max(v2, 0.0))
    torso = np.array([w[0] + h, w[1] + _TORSO_Y_OFFSET, -drop])
    s = torso + _SHOULDER_IN_TORSO
    sw = w - s
    d = float(np.linalg.norm(sw))
    u = sw / d
    a, b = _UPPER_ARM, _FOREARM
    d_c = min(max(d, abs(a - b) + 1e-6), a + b - 1e-6)
    x = (a * a - b * b + d_c * d_c) / (2.0 * d_c)
    r = np.sqrt(max(a * a - x * x, 0.0))
    n = _ELBOW_POLE - (_ELBOW_POLE @ u) * u
    n /= np.linalg.norm(n)
    e = s + x * u + r * n
    # the forearm ends at the wrist even if clamping above moved the elbow
    return HumanPose(
        torso_pos=torso,
        shoulder=s,
        elbow=e,
        wrist=w,
        upper_arm_pos=0.5 * (s + e),
        upper_arm_quat=_quat_z_to(e - s),
        forearm_pos=0.5 * (e + w),
        forearm_quat=_quat_z_to(w - e),
    )
