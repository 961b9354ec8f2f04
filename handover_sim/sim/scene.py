"""The MuJoCo handover scene: a KUKA iiwa 14 with a parallel-jaw gripper, a person holding a cup.

The model is composed from the MJCF files in ``assets/`` with :mod:`dm_control.mjcf`:
``iiwa14.xml`` gets ``gripper.xml`` attached at its ``flange`` site and is attached to ``scene.xml``
at the robot mount (world (0, 0, 0.75)); ``cup.xml`` is attached with a free joint; ``human.xml``
is attached and its mocap bodies are lifted to be direct children of the world (MuJoCo requires
it; dm_control wraps every attached model in a frame body). An equality weld holds the cup in the
human's hand until :meth:`HandoverScene.release_cup`.

Layout (world frame, z up, metres): see ``assets/README.md``. Names used by :meth:`site_pos` and
friends: ``flange``, ``grasp``, ``cup_grasp``, ``cup``, ``wrist`` (or any full site name of the
compiled model, e.g. ``"iiwa14/gripper/grasp"``).

Physics: ``timestep`` 0.002 s, ``implicitfast`` integrator, elliptic friction cones with
``impratio`` 10; control at 100 Hz (:attr:`HandoverScene.control_dt` = 0.01 s, 5 substeps).
"""

from __future__ import annotations

import math
from pathlib import Path

import mujoco
import numpy as np

from handover_sim._fast import as_slice as _as_slice
from handover_sim._fast import clip
from handover_sim.errors import InvalidInputError, ModelElementError, PhysicsError, UnknownNameError
from handover_sim.geometry import check_vector
from handover_sim.sim.body import WRIST_START, HumanPose, human_pose
from handover_sim.sim.compose import build_model_xml, cached_model_xml
from handover_sim.sim.human import HANDOVER_BOX
from handover_sim.sim.layout import (  # the scene's numbers, re-exported
    ARM_JOINTS, ASSETS_DIR, CONTROL_DT, CUP_OFFSET_IN_WRIST, GRASP_SEED_Q, HOME_Q, ROBOT_BASE_WORLD, Pose)

__all__ = [
    "ASSETS_DIR",
    "ARM_JOINTS",
    "HOME_Q",
    "GRASP_SEED_Q",
    "ROBOT_BASE_WORLD",
    "WRIST_START",
    "CUP_OFFSET_IN_WRIST",
    "HANDOVER_BOX",
    "ModelElementError",
    "CONTROL_DT",
    "Pose",
    "HumanPose",
    "human_pose",
    "build_model_xml",
    "HandoverScene",
]


def _finite_vector(x, n: int, name: str) -> np.ndarray:
    """:func:`check_vector` (a float copy of shape (n,), finite), with one finiteness test for
    the common finite input."""
    if type(x) is np.ndarray and x.shape == (n,) and x.dtype == np.float64 \
            and math.isfinite(float(x.sum())):
        return x.copy()
    return check_vector(x, n, name)


_SITE_ALIASES = {
    "flange": "iiwa14/flange",
    "grasp": "iiwa14/gripper/grasp",
    "cup_grasp": "cup/cup_grasp",
    "cup": "cup/cup",
    "wrist": "human/wrist",
}


class HandoverScene:
    """The compiled handover scene with named handles and the queries an episode needs.

    Parameters
    ----------
    assets_dir : path, optional
        Folder of the MJCF files (default ``assets/`` of the repository).

    Attributes
    ----------
    model, data : mujoco.MjModel, mujoco.MjData
    control_dt : float
        Control period, 0.01 s.
    n_substeps : int
        Physics steps per control period (5 at the 0.002 s timestep).
    joint_range : array (7, 2)
        Arm joint limits (rad).
    velocity_limits : array (7,)
        Arm joint velocity limits (rad/s), from ``<custom><numeric name="velocity_limits">``.
    torque_limits : array (7,)
        Arm actuator force limits (N m).
    cup_offset_in_wrist : Pose
        Pose of ``cup_grasp`` in the wrist frame while the cup is welded to the hand.
    """

    def __init__(self, *, assets_dir: Path | str | None = None):
        self.xml = cached_model_xml(assets_dir)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        m = self.model
        ts = float(m.opt.timestep)
        self.control_dt = CONTROL_DT
        self.n_substeps = int(round(CONTROL_DT / ts))
        if abs(self.n_substeps * ts - CONTROL_DT) > 1e-12:
            raise PhysicsError(f"timestep {ts} s does not divide the control period {CONTROL_DT} s")

        def oid(kind: mujoco.mjtObj, name: str) -> int:
            i = mujoco.mj_name2id(m, kind, name)
            if i < 0:
                raise ModelElementError(kind.name.removeprefix("mjOBJ_").lower(), name)
            return i

        J, A, B, G = mujoco.mjtObj.mjOBJ_JOINT, mujoco.mjtObj.mjOBJ_ACTUATOR, mujoco.mjtObj.mjOBJ_BODY, mujoco.mjtObj.mjOBJ_GEOM
        self.arm_joint_names = tuple(f"iiwa14/{j}" for j in ARM_JOINTS)
        self.arm_joint_ids = np.array([oid(J, n) for n in self.arm_joint_names])
        self.arm_qpos_adr = m.jnt_qposadr[self.arm_joint_ids].copy()
        self.arm_dof_adr = m.jnt_dofadr[self.arm_joint_ids].copy()
        self.arm_actuator_ids = np.array([oid(A, f"iiwa14/actuator{i}") for i in range(1, 8)])
        self.gripper_actuator_id = oid(A, "iiwa14/gripper/fingers")
        self.finger_joint_ids = np.array(
            [oid(J, "iiwa14/gripper/left_finger_joint"), oid(J, "iiwa14/gripper/right_finger_joint")]
        )
        self.cup_weld_id = oid(mujoco.mjtObj.mjOBJ_EQUALITY, "cup_weld")
        self.cup_body_id = oid(B, "cup/cup")
        self.cup_joint_id = int(m.body_jntadr[oid(B, "cup/")])  # the free joint on the cup's frame
        self.home_key_id = oid(mujoco.mjtObj.mjOBJ_KEY, "home")
        self.wrist_mocap = int(m.body_mocapid[oid(B, "human/wrist")])
        self.torso_mocap = int(m.body_mocapid[oid(B, "human/torso")])
        self.upper_arm_mocap = int(m.body_mocapid[oid(B, "human/upper_arm")])
        self.forearm_mocap = int(m.body_mocapid[oid(B, "human/forearm")])
        self.camera_names = tuple(m.camera(i).name for i in range(m.ncam))

        # geom groups by body
        robot_root = oid(B, "iiwa14/")
        robot_bodies = {b for b in range(m.nbody) if self._descends(b, robot_root)}
        left_b, right_b = oid(B, "iiwa14/gripper/left_finger"), oid(B, "iiwa14/gripper/right_finger")
        human_bodies = {oid(B, f"human/{n}") for n in ("torso", "upper_arm", "forearm", "wrist")}
        gb = m.geom_bodyid
        colliding = (m.geom_contype != 0) | (m.geom_conaffinity != 0)
        self._robot_geoms = np.array([g for g in range(m.ngeom) if gb[g] in robot_bodies and colliding[g]])
        self._left_geoms = np.array([g for g in range(m.ngeom) if gb[g] == left_b and colliding[g]])
        self._right_geoms = np.array([g for g in range(m.ngeom) if gb[g] == right_b and colliding[g]])
        self._human_geoms = np.array([g for g in range(m.ngeom) if gb[g] in human_bodies and colliding[g]])
        self._cup_geoms = np.array([g for g in range(m.ngeom) if gb[g] == self.cup_body_id and colliding[g]])
        self._table_geoms = np.array([oid(G, n) for n in ("floor", "pedestal")])

        self.joint_range = m.jnt_range[self.arm_joint_ids].copy()
        self.torque_limits = m.actuator_forcerange[self.arm_actuator_ids, 1].copy()
        self.velocity_limits = np.array(m.numeric("iiwa14/velocity_limits").data, dtype=float)
        self._ctrl_range = m.actuator_ctrlrange[self.arm_actuator_ids].copy()
        self._ctrl_lo, self._ctrl_hi = self._ctrl_range[:, 0].copy(), self._ctrl_range[:, 1].copy()
        self.cup_offset_in_wrist = CUP_OFFSET_IN_WRIST
        self._site_ids: dict = {}
        self._pose_cache: dict = {}  # wrist position bytes -> HumanPose (a pure function of it)
        # one label per geom for the contact queries: bit 0 left finger, 1 right finger, 2 cup,
        # 3 robot, 4 human, 5 floor or pedestal (one pass over the contacts answers them all)
        lab = np.zeros(m.ngeom, dtype=np.int64)
        for bit, geoms in enumerate((self._left_geoms, self._right_geoms, self._cup_geoms,
                                     self._robot_geoms, self._human_geoms, self._table_geoms)):
            lab[np.asarray(geoms, dtype=int)] |= 1 << bit
        self._geom_label = lab
        # the queries of every control step: consecutive addresses index by a slice (the same
        # entries), and the Jacobian buffers are reused (mj_jacSite clears them before writing)
        self._arm_q = _as_slice(self.arm_qpos_adr)
        self._arm_v = _as_slice(self.arm_dof_adr)
        self._arm_act = _as_slice(self.arm_actuator_ids)
        self._jacp = np.zeros((3, m.nv))
        self._jacr = np.zeros((3, m.nv))
        self.reset()

    def _descends(self, b: int, root: int) -> bool:
        while b != 0:
            if b == root:
                return True
            b = int(self.model.body_parentid[b])
        return root == 0

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Home keyframe: arm at HOME_Q, gripper open, human at the start pose, cup welded to the hand."""
        mujoco.mj_resetDataKeyframe(self.model, self.data, self.home_key_id)
        mujoco.mj_forward(self.model, self.data)

    def set_arm_target(self, q: np.ndarray) -> None:
        """Set the 7 position-servo targets (rad), clipped to the joint range."""
        q = _finite_vector(q, 7, "q")
        self.data.ctrl[self._arm_act] = clip(q, self._ctrl_lo, self._ctrl_hi)

    def set_gripper(self, cmd: float) -> None:
        """Gripper command: 0 = open (12.2 cm between the pads), 1 = closed; clipped to [0, 1]."""
        c = float(cmd)
        if not np.isfinite(c):
            raise InvalidInputError(f"gripper command: expected a finite number in [0, 1], got {cmd!r}")
        self.data.ctrl[self.gripper_actuator_id] = min(max(c, 0.0), 1.0)

    def set_wrist(self, p_wrist_world: np.ndarray) -> HumanPose:
        """Move the human's wrist mocap body to ``p_wrist_world`` (3,); torso and arm follow.

        Takes effect in the next :meth:`step` (the weld then pulls the cup along). Returns the pose
        (read-only arrays: poses are cached per wrist position).
        """
        p = np.asarray(p_wrist_world, dtype=float)
        key = p.tobytes() if p.shape == (3,) else None
        hp = self._pose_cache.get(key) if key is not None else None
        if hp is None:
            hp = human_pose(p_wrist_world)
            for a in hp:
                a.setflags(write=False)  # shared by the cache
            if key is not None:
                if len(self._pose_cache) >= 20000:  # episodes of one motion replay the same wrist rows
                    self._pose_cache.clear()
                self._pose_cache[key] = hp
        d = self.data
        d.mocap_pos[self.wrist_mocap] = hp.wrist
        d.mocap_pos[self.torso_mocap] = hp.torso_pos
        d.mocap_pos[self.upper_arm_mocap] = hp.upper_arm_pos
        d.mocap_quat[self.upper_arm_mocap] = hp.upper_arm_quat
        d.mocap_pos[self.forearm_mocap] = hp.forearm_pos
        d.mocap_quat[self.forearm_mocap] = hp.forearm_quat
        return hp

    def place_cup_in_hand(self) -> None:
        """Teleport the cup (free joint) to its welded pose at the current wrist, zero velocity.

        Use after a large :meth:`set_wrist` jump so the weld does not have to drag the cup.
        """
        adr = self.model.jnt_qposadr[self.cup_joint_id]
        vadr = self.model.jnt_dofadr[self.cup_joint_id]
        self.data.qpos[adr : adr + 3] = self.data.mocap_pos[self.wrist_mocap] + CUP_OFFSET_IN_WRIST.pos
        self.data.qpos[adr + 3 : adr + 7] = [1.0, 0.0, 0.0, 0.0]
        self.data.qvel[vadr : vadr + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def release_cup(self) -> None:
        """Switch the hand-cup weld off: from now on only the gripper (or gravity) holds the cup."""
        self.data.eq_active[self.cup_weld_id] = 0

    @property
    def cup_attached(self) -> bool:
        """Whether the hand-cup weld is active."""
        return bool(self.data.eq_active[self.cup_weld_id])

    def step(self, n: int = 1) -> None:
        """Advance ``n`` physics steps (``n * model.opt.timestep`` s)."""
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise InvalidInputError(f"n: expected a positive integer, got {n!r}")
        mujoco.mj_step(self.model, self.data, nstep=int(n))

    def step_control(self) -> None:
        """Advance one control period (``n_substeps`` physics steps, 0.01 s)."""
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    # ---------------------------------------------------------------- queries
    @property
    def time(self) -> float:
        """Simulation time (s)."""
        return float(self.data.time)

    def arm_qpos(self) -> np.ndarray:
        """(7,) arm joint angles (rad), a copy."""
        return self.data.qpos[self._arm_q].copy()

    def arm_qvel(self) -> np.ndarray:
        """(7,) arm joint velocities (rad/s), a copy."""
        return self.data.qvel[self._arm_v].copy()

    def arm_torque(self) -> np.ndarray:
        """(7,) arm actuator forces (N m) of the last step."""
        return self.data.actuator_force[self.arm_actuator_ids].copy()

    def gripper_opening(self) -> float:
        """Distance between the finger pads (m): 0.122 open, 0.07 on the cup, 0.002 fully closed."""
        q = self.data.qpos[self.model.jnt_qposadr[self.finger_joint_ids]]
        return float(0.122 - q.sum())

    def site_id(self, name: str) -> int:
        """Site id of an alias (flange, grasp, cup_grasp, cup, wrist) or a full site name."""
        i = self._site_ids.get(name)
        if i is not None:
            return i
        full = _SITE_ALIASES.get(name, name)
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, str(full))
        if i < 0:
            valid = list(_SITE_ALIASES) + [self.model.site(k).name for k in range(self.model.nsite)]
            raise UnknownNameError("site", name, valid)
        if isinstance(name, str):
            self._site_ids[name] = i  # names are fixed once the model is compiled
        return i

    def site_pos(self, name: str) -> np.ndarray:
        """(3,) world position of a site (m), a copy (as of the last step/forward)."""
        return self.data.site_xpos[self.site_id(name)].copy()

    def site_xmat(self, name: str) -> np.ndarray:
        """(3, 3) world orientation of a site (columns = site axes), a copy."""
        return self.data.site_xmat[self.site_id(name)].reshape(3, 3).copy()

    def site_jacobian(self, name: str = "grasp", *, rotation: bool = False) -> np.ndarray:
        """(3, 7) translational Jacobian of a site's world position w.r.t. the arm joints (m/rad),
        at the current state (the robot's own kinematics, as a real controller would know them);
        with ``rotation=True`` (6, 7): translational rows, then the rotational ones (world
        angular velocity per joint velocity, 1/1)."""
        jacp = self._jacp
        jacr = self._jacr if rotation else None
        mujoco.mj_jacSite(self.model, self.data, jacp, jacr, self.site_id(name))
        v = self._arm_v
        if rotation:
            J = np.empty((6, self.arm_dof_adr.shape[0]), order="F")  # the layout it always had
            J[:3] = jacp[:, v]
            J[3:] = jacr[:, v]
            return J
        return jacp[:, v].copy()

    def site_pose_at(self, q: np.ndarray, name: str = "grasp") -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics: (position (3,), orientation (3, 3)) of a site with the arm at joint
        positions ``q`` (7,), rad; the scene's own state is left untouched."""
        q = np.asarray(q, dtype=float)
        if q.shape != (len(self.arm_qpos_adr),) or not np.all(np.isfinite(q)):
            raise InvalidInputError(f"q must be {len(self.arm_qpos_adr)} finite joint positions, got {q!r}")
        if getattr(self, "_fk_data", None) is None:
            self._fk_data = mujoco.MjData(self.model)
        d = self._fk_data
        d.qpos[:] = self.model.qpos0
        d.qpos[self.arm_qpos_adr] = q
        mujoco.mj_kinematics(self.model, d)
        sid = self.site_id(name)
        return d.site_xpos[sid].copy(), d.site_xmat[sid].reshape(3, 3).copy()

    def joint_id(self, name: str) -> int:
        """Joint id of an arm joint name (``joint1``..``joint7``) or a full joint name."""
        full = f"iiwa14/{name}" if name in ARM_JOINTS else name
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, str(full))
        if i < 0:
            valid = list(ARM_JOINTS) + [self.model.joint(k).name for k in range(self.model.njnt)]
            raise UnknownNameError("joint", name, valid)
        return i

    def camera_id(self, name: str) -> int:
        """Camera id; unknown name -> UnknownNameError listing the cameras."""
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, str(name))
        if i < 0:
            raise UnknownNameError("camera", name, self.camera_names)
        return i

    def contact_flags(self) -> tuple[bool, bool, bool, bool]:
        """(left finger on the cup, right finger on the cup, robot on the person, robot on the floor
        or pedestal) from one pass over the current contacts."""
        n = self.data.ncon
        if n == 0:
            return False, False, False, False
        c = self.data.contact
        lab = self._geom_label
        left = right = human = table = False
        # a few contacts at a time: a plain loop over the pairs' labels, either order
        for x, y in zip(lab[c.geom1[:n]].tolist(), lab[c.geom2[:n]].tolist()):
            if x == 0 or y == 0:
                continue
            left = left or (x & 1 and y & 4) or (y & 1 and x & 4)
            right = right or (x & 2 and y & 4) or (y & 2 and x & 4)
            human = human or (x & 8 and y & 16) or (y & 8 and x & 16)
            table = table or (x & 8 and y & 32) or (y & 8 and x & 32)
        return bool(left), bool(right), bool(human), bool(table)

    def finger_cup_contacts(self) -> tuple[bool, bool]:
        """(left, right): whether each finger touches the cup."""
        left, right, _, _ = self.contact_flags()
        return left, right

    def robot_human_contact(self) -> bool:
        """Whether any robot geom (arm or gripper) touches the person."""
        return self.contact_flags()[2]

    def robot_table_contact(self) -> bool:
        """Whether any robot geom touches the floor or the pedestal."""
        return self.contact_flags()[3]

    def cup_height(self) -> float:
        """Height of the cup's centre above the floor (m)."""
        return float(self.data.xpos[self.cup_body_id][2])

    def cup_in_gripper(self, *, tol: float = 0.03) -> bool:
        """Both fingers touch the cup and its centre is within ``tol`` (m) of the grasp site."""
        left, right = self.finger_cup_contacts()
        return self.cup_near_grasp(tol=tol) and bool(left and right)

    def cup_near_grasp(self, *, tol: float = 0.03) -> bool:
        """The cup's centre is within ``tol`` (m) of the grasp site."""
        d = self.data.site_xpos
        return bool(np.linalg.norm(d[self.site_id("cup")] - d[self.site_id("grasp")]) < tol)

    def warnings(self) -> dict[str, int]:
        """Nonzero MuJoCo warning counters by name (``mjtWarning``), e.g. ``{"mjWARN_BADQACC": 1}``."""
        if not self.data.warning.number.any():
            return {}
        out = {}
        for i in range(len(self.data.warning)):
            k = int(self.data.warning[i].number)
            if k:
                out[mujoco.mjtWarning(i).name] = k
        return out

    def check_warnings(self) -> None:
        """Raise PhysicsError naming the warnings if any counter is nonzero."""
        w = self.warnings()
        if w:
            raise PhysicsError(f"MuJoCo warnings (expected none): {w}")
