"""The handover task: initialize, observe, step, outcome; and the one episode loop.

The task knows nothing of ProMPs: the robot is driven by anything with the :class:`Policy`
protocol. At every control step (``scene.control_dt``) the human's wrist is moved along its
script, the policy receives an :class:`Observation` (the wrist as a motion-capture system would
report it: noisy, NaN while occluded; the robot's own joint state and grasp-site kinematics) and
returns an :class:`Action` (joint targets, gripper command); a rate-limited controller turns it
into servo targets and physics advances ``scene.n_substeps`` steps. The evaluation
(:func:`handover_sim.sim.episode.run_episode`) and the teacher's playback of a demonstration
(:func:`handover_sim.sim.teacher.playback`) both run :func:`run_task`.

The human lets go of the cup once both fingers have held it (touching it, gripper closing)
continuously for ``TaskConfig.release_hold``, then withdraws the hand. Open fingers pressed
against the cup do not count as holding it. The episode succeeds if the cup is still in the
gripper ``TaskConfig.settle`` seconds after the release while the robot carries it away.

Outcomes (``EpisodeResult.outcome``), the one vocabulary of the package:

``success``            the cup was taken and is held.
``human_contact``      a robot geom touched the human's body, arm or hand.
``dropped``            the cup left the gripper (or fell) after the human released it.
``timeout``            no handover by the human's arrival + ``TaskConfig.timeout_after``.
``physics_warning``    MuJoCo raised a warning (its name is in ``EpisodeResult.detail``).
``limit_violation``    a joint left its range or exceeded its velocity limit.
``table_contact``      the robot hit the table.
``declined``           the policy declined the movement (it fits no learned phase) and stayed home.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from handover_sim._fast import clip
from handover_sim._rng import check_random_state
from handover_sim.errors import InvalidInputError

__all__ = [
    "OUTCOMES",
    "Observation",
    "Action",
    "Policy",
    "HumanScript",
    "TaskConfig",
    "EpisodeResult",
    "HandoverTask",
    "run_task",
]

OUTCOMES = (
    "success",
    "human_contact",
    "dropped",
    "timeout",
    "physics_warning",
    "limit_violation",
    "table_contact",
    "declined",
)


@dataclass(frozen=True)
class Observation:
    """What the policy sees at one control step.

    Attributes
    ----------
    t : float
        Time since the human started moving, s.
    step : int
        Control step index, ``t = step * dt``.
    wrist : ndarray, shape (3,)
        Observed human wrist position in the world frame, m; NaN where occluded.
    q, qd : ndarray, shape (7,)
        Measured robot joint positions (rad) and velocities (rad/s).
    grasp_pos : ndarray, shape (3,)
        The robot's grasp-site position from its own forward kinematics, m.
    grasp_jac : ndarray, shape (3, 7)
        Translational Jacobian of the grasp site w.r.t. the arm joints (m/rad).
    fingers_on_cup : tuple of bool
        (left, right) finger touching the cup (tactile sensing).
    cup_released : bool
        The human has let go of the cup.
    grasp_rot : ndarray, shape (3, 3), optional
        The grasp site's orientation (columns = site axes, world frame) from forward kinematics.
    grasp_jac_rot : ndarray, shape (3, 7), optional
        Rotational Jacobian of the grasp site (world angular velocity per joint velocity).
    """

    t: float
    step: int
    wrist: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    grasp_pos: np.ndarray
    grasp_jac: np.ndarray
    fingers_on_cup: tuple[bool, bool]
    cup_released: bool
    grasp_rot: np.ndarray | None = None
    grasp_jac_rot: np.ndarray | None = None


@dataclass(frozen=True)
class Action:
    """A policy's command: joint position targets (7,) in rad and a gripper command 0 (open) .. 1."""

    q_target: np.ndarray
    gripper: float


@runtime_checkable
class Policy(Protocol):
    """Anything that can drive the robot through an episode."""

    def reset(self, *, q0: np.ndarray, dt: float) -> None:
        """Start a new episode with the robot at ``q0`` (7,), control period ``dt`` s."""

    def act(self, obs: Observation) -> Action:
        """Return the command for this control step."""

    @property
    def declined(self) -> bool:
        """True if the policy has decided the movement fits nothing it learned and will not reach."""


@runtime_checkable
class HumanScript(Protocol):
    """The human's scripted wrist: ``wrist(t)`` (N, 3) m for times ``t`` (N,) s, arrival ``t_end`` s."""

    t_end: float

    def wrist(self, t: np.ndarray) -> np.ndarray:
        """Wrist positions (world, m) at times t."""


@dataclass(frozen=True)
class TaskConfig:
    """Task settings (units in names or comments).

    Attributes
    ----------
    obs_noise_std : float
        Motion-capture noise on every wrist coordinate, m (about 1 mm for a marker system).
    occlusion : tuple of (float, float) or None
        ``(t_start, t_end)`` in s during which the wrist is not observed (NaN).
    release_hold : float
        Both fingers must touch the cup this long before the human lets go, s.
    settle : float
        After the release the cup must stay in the gripper this long for success, s.
    timeout_after : float
        Time after the human's arrival by which the handover must have happened, s.
    withdraw : float
        After letting go the human pulls the hand back (+x) by this much, m, in ``withdraw_time``.
    withdraw_time : float
        Duration of the withdrawal (smoothstep), s.
    velocity_margin : float
        A joint velocity above ``(1 + margin) * limit`` counts as a limit violation.
    position_margin : float
        A joint beyond its range by more than this counts as a limit violation, rad.
    velocity_scale : float
        The controller commands at most this fraction of the joint velocity limits: the servos
        overshoot a rate-limited command by a few percent.
    """

    obs_noise_std: float = 0.001
    occlusion: tuple[float, float] | None = None
    release_hold: float = 0.1
    settle: float = 1.5
    timeout_after: float = 3.0
    withdraw: float = 0.25
    withdraw_time: float = 0.5
    velocity_margin: float = 0.05
    position_margin: float = 0.01
    velocity_scale: float = 0.85


@dataclass
class EpisodeResult:
    """Outcome and logs of one episode. Arrays are sampled at the control period ``dt``; row k
    holds the state before the physics of step k (``cup_height``: after it)."""

    outcome: str
    detail: str
    dt: float
    t: np.ndarray  # (T,)
    wrist_true: np.ndarray  # (T, 3)
    wrist_obs: np.ndarray  # (T, 3)
    q: np.ndarray  # (T, 7) measured
    q_cmd: np.ndarray  # (T, 7) servo targets after the controller
    gripper: np.ndarray  # (T,)
    grasp_pos: np.ndarray  # (T, 3)
    cup_grasp_pos: np.ndarray  # (T, 3)
    t_close: float | None  # first time the gripper was commanded closed, s
    t_release: float | None  # time the human let go, s
    grasp_error: float | None  # |grasp site - cup grasp point| when the gripper was commanded closed, m
    policy_ms: np.ndarray  # (T,) wall time of each policy call, ms
    max_velocity_ratio: float  # max over time and joints of |qd| / limit
    limit_clips: int  # control steps in which the controller had to rate-limit the command
    warnings: dict[str, int] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.outcome == "success"

    def summary(self) -> dict[str, Any]:
        """Scalars only, JSON-ready."""
        d = {k: v for k, v in asdict(self).items() if not isinstance(v, np.ndarray)}
        d["policy_ms_median"] = float(np.median(self.policy_ms)) if self.policy_ms.size else None
        return d


_LOGS = ("t", "wrist_true", "wrist_obs", "q", "q_cmd", "gripper", "grasp_pos", "cup_grasp_pos", "policy_ms")


class HandoverTask:
    """One handover in a scene: the human's script, the senses, the controller and the rules.

    Parameters
    ----------
    scene : HandoverScene
        The physics scene; :meth:`initialize` resets it.
    human : HumanScript
        The human's wrist movement (e.g. a :class:`~handover_sim.sim.human.HumanMotion`).
    config : TaskConfig
    controller : JointTrajectoryController, optional
        Default: from the scene's limits at ``config.velocity_scale``.
    """

    def __init__(self, scene, human: HumanScript, *, config: TaskConfig = TaskConfig(), controller=None):
        self.scene = scene
        self.human = human
        self.config = config
        self.controller = controller
        self.dt = float(scene.control_dt)

    @property
    def n_max(self) -> int:
        """Control steps at most (every episode ends earlier by the rules)."""
        c = self.config
        return int(np.ceil((self.human.t_end + c.timeout_after + c.settle + 0.5) / self.dt)) + 1

    def initialize(self, rng: int | np.random.Generator | None = 0) -> np.ndarray:
        """Reset the scene with the cup at rest in the hand at the script's start; returns the
        robot's joints q0 (7,), rad. ``rng`` seeds the observation noise."""
        from handover_sim.sim.controller import JointTrajectoryController

        scene = self.scene
        self._rng = check_random_state(rng)
        scene.reset()
        scene.set_wrist(np.asarray(self.human.wrist(np.array([0.0]))[0], dtype=float))
        scene.place_cup_in_hand()
        if self.controller is None:
            self.controller = JointTrajectoryController.from_scene(scene, velocity_scale=self.config.velocity_scale)
        q0 = scene.arm_qpos().copy()
        self.controller.reset(q0, 0.0)
        self._vel_lim = np.asarray(scene.velocity_limits, dtype=float)
        self._jr = np.asarray(scene.joint_range, dtype=float)
        self.logs: dict[str, list] = {k: [] for k in _LOGS}
        self.cup_height: list[float] = []
        self.t_close = self.t_release = self.grasp_error = None
        self._both_since: float | None = None
        self.max_velocity_ratio = 0.0
        self._withdraw_from: np.ndarray | None = None
        self.warnings: dict[str, int] = {}
        self._k = -1
        # the scripted wrist at every control step, in one call (row k at time k dt)
        self._wrist_script = np.asarray(self.human.wrist(np.arange(self.n_max) * self.dt), dtype=float)
        self._grasp_site = scene.site_id("grasp")
        self._cup_grasp_site = scene.site_id("cup_grasp")
        self._flags = scene.contact_flags()  # contacts of the current state, one pass per step
        return q0

    def observe(self, k: int) -> Observation:
        """Move the human to step ``k`` and return what the robot senses."""
        scene, c = self.scene, self.config
        t = k * self.dt
        self._k, self._t = k, t
        if k < self._wrist_script.shape[0]:
            p_wrist = self._wrist_script[k]
        else:
            p_wrist = np.asarray(self.human.wrist(np.array([t]))[0], dtype=float)
        if self.t_release is not None:
            s = min(1.0, (t - self.t_release) / c.withdraw_time)
            s = s * s * (3 - 2 * s)
            p_wrist = self._withdraw_from + np.array([c.withdraw * s, 0.0, 0.0])
        scene.set_wrist(p_wrist)
        self._p_wrist = p_wrist
        y = p_wrist + c.obs_noise_std * self._rng.standard_normal(3)
        if c.occlusion is not None and c.occlusion[0] <= t < c.occlusion[1]:
            y = np.full(3, np.nan)
        left, right = self._flags[0], self._flags[1]
        jac = scene.site_jacobian("grasp", rotation=True)
        d, g = scene.data, self._grasp_site
        return Observation(
            t=t, step=k, wrist=y, q=scene.arm_qpos(), qd=scene.arm_qvel(),
            grasp_pos=d.site_xpos[g].copy(), grasp_jac=jac[:3],
            fingers_on_cup=(bool(left), bool(right)),
            cup_released=self.t_release is not None,
            grasp_rot=d.site_xmat[g].reshape(3, 3).copy(), grasp_jac_rot=jac[3:],
        )

    def step(self, obs: Observation, action: Action, *, policy_ms: float = 0.0) -> None:
        """Command the robot and advance the physics by one control period."""
        scene = self.scene
        cmd = self.controller.step(action.q_target, float(clip(action.gripper, 0.0, 1.0)))
        q_cmd, g = cmd.q, cmd.gripper
        self._g = g
        xpos = scene.data.site_xpos
        if action.gripper > 0.5 and self.t_close is None:
            self.t_close = obs.t
            self.grasp_error = float(np.linalg.norm(xpos[self._grasp_site] - xpos[self._cup_grasp_site]))
        scene.set_arm_target(q_cmd)
        scene.set_gripper(g)
        logs = self.logs
        logs["policy_ms"].append(policy_ms)
        for name, v in (("t", obs.t), ("wrist_true", self._p_wrist), ("wrist_obs", obs.wrist), ("q", obs.q),
                        ("q_cmd", q_cmd), ("gripper", g), ("grasp_pos", obs.grasp_pos),
                        ("cup_grasp_pos", xpos[self._cup_grasp_site].copy())):
            logs[name].append(v)
        scene.step_control()
        self._flags = scene.contact_flags()
        self.cup_height.append(scene.cup_height())

    def outcome(self, *, declined: bool = False) -> tuple[str, str] | None:
        """After a step: (outcome, detail) if the episode ends now, else None. Applies the release
        rule. ``declined``: the policy has declined the movement."""
        scene, c, t, dt = self.scene, self.config, self._t, self.dt
        w = scene.warnings()
        if w:
            self.warnings = dict(w)
            return "physics_warning", ", ".join(f"{n}={k}" for n, k in w.items())
        left, right, human, table = self._flags
        if human:
            return "human_contact", f"at t={t + dt:.2f} s"
        if table:
            return "table_contact", f"at t={t + dt:.2f} s"
        q_now, qd_now = scene.arm_qpos(), scene.arm_qvel()
        vel_lim, jr = self._vel_lim, self._jr
        ratio = float(np.max(np.abs(qd_now) / vel_lim))
        self.max_velocity_ratio = max(self.max_velocity_ratio, ratio)
        if ratio > 1.0 + c.velocity_margin:
            j = int(np.argmax(np.abs(qd_now) / vel_lim))
            return "limit_violation", f"joint {j + 1} velocity {qd_now[j]:.3f} rad/s > {vel_lim[j]:.3f}"
        below, above = q_now < jr[:, 0] - c.position_margin, q_now > jr[:, 1] + c.position_margin
        if below.any() or above.any():
            j = int(np.argmax(below | above))
            return "limit_violation", f"joint {j + 1} at {q_now[j]:.3f} rad outside {jr[j]}"
        t_next = t + dt
        if self.t_release is None:
            if left and right and self._g >= 0.5:  # held: both fingers on the cup, gripper closing
                self._both_since = t_next if self._both_since is None else self._both_since
                if t_next - self._both_since >= c.release_hold - 1e-9:
                    scene.release_cup()
                    self.t_release = t_next
                    self._withdraw_from = self._p_wrist.copy()
            else:
                self._both_since = None
            if self.t_release is None and declined and t_next > self.human.t_end + 0.5:
                return "declined", "the policy found the movement fits no learned phase"
            if self.t_release is None and t_next > self.human.t_end + c.timeout_after:
                return "timeout", f"no handover {c.timeout_after:.1f} s after the human arrived"
        else:
            if not (left and right and scene.cup_near_grasp()):  # scene.cup_in_gripper()
                return "dropped", f"cup left the gripper {t_next - self.t_release:.2f} s after release"
            if t_next - self.t_release >= c.settle:
                return "success", ""
        return None

    def result(self, outcome: str, detail: str) -> EpisodeResult:
        """The episode's :class:`EpisodeResult`."""
        arr = {k: np.asarray(v, dtype=float) for k, v in self.logs.items()}
        return EpisodeResult(
            outcome=outcome, detail=detail, dt=self.dt, t=arr["t"], wrist_true=arr["wrist_true"],
            wrist_obs=arr["wrist_obs"], q=arr["q"], q_cmd=arr["q_cmd"], gripper=arr["gripper"],
            grasp_pos=arr["grasp_pos"], cup_grasp_pos=arr["cup_grasp_pos"], t_close=self.t_close,
            t_release=self.t_release, grasp_error=self.grasp_error, policy_ms=arr["policy_ms"],
            max_velocity_ratio=self.max_velocity_ratio, limit_clips=int(self.controller.n_clipped_),
            warnings=self.warnings,
        )


def run_task(task: HandoverTask, policy: Policy, *, rng: int | np.random.Generator | None = 0,
             on_step=None) -> EpisodeResult:
    """The episode loop: initialize, then observe, act, step and check until an outcome.

    Parameters
    ----------
    task : HandoverTask
    policy : Policy
    rng : int or Generator
        Seed of the observation noise.
    on_step : callable, optional
        ``on_step(scene, obs)`` after every physics advance (e.g. to record video frames); it must
        not change the simulation state.
    """
    if not isinstance(policy, Policy):
        raise InvalidInputError(
            f"policy must have reset(q0=, dt=), act(obs) and declined; got {type(policy).__name__}"
        )
    q0 = task.initialize(rng)
    policy.reset(q0=q0, dt=task.dt)
    end = None
    for k in range(task.n_max):
        obs = task.observe(k)
        tic = time.perf_counter()
        action = policy.act(obs)
        ms = (time.perf_counter() - tic) * 1e3
        task.step(obs, action, policy_ms=ms)
        if on_step is not None:
            on_step(task.scene, obs)
        end = task.outcome(declined=policy.declined)
        if end is not None:
            break
    if end is None:  # pragma: no cover - the rules above end every episode before n_max
        end = ("timeout", "episode length exhausted")
    return task.result(*end)
