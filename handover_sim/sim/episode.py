"""One closed-loop handover: scripted human, a policy, the controller, physics, outcome and metrics.

The episode knows nothing of ProMPs: the policy is anything with the :class:`Policy` protocol. At
every control step (``scene.control_dt``, 100 Hz) the human's wrist is moved along its scripted path,
the policy receives an :class:`Observation` (the wrist as a motion-capture system would report it:
noisy, NaN while occluded; the robot's own joint state and grasp-site position) and returns an
:class:`Action` (joint targets, gripper command), the controller turns it into servo targets within
the joint-position and -velocity limits, and physics advances ``scene.n_substeps`` steps.

The human lets go of the cup once both fingers have held it (touching it, gripper closing)
continuously for ``EpisodeConfig.release_hold`` (0.1 s, as in NVlabs handover-sim), then withdraws
the hand. Open fingers pressed against the cup do not count as holding it. The
episode succeeds if the cup is still in the gripper ``EpisodeConfig.settle`` seconds after the
release while the robot carries it away.

Outcomes (``EpisodeResult.outcome``):

``success``            the cup was taken and is held.
``human_contact``      a robot geom touched the human's body, arm or hand.
``dropped``            the cup left the gripper (or fell) after the human released it.
``timeout``            no handover by ``motion.t_end + EpisodeConfig.timeout_after``.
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

from handover_sim.errors import InvalidInputError

__all__ = [
    "Observation",
    "Action",
    "Policy",
    "EpisodeConfig",
    "EpisodeResult",
    "run_episode",
    "OUTCOMES",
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


@dataclass(frozen=True)
class EpisodeConfig:
    """Episode settings (units in names or comments).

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
        After letting go the human pulls the hand back (+x) by this much, m.
    velocity_margin : float
        A joint velocity above ``(1 + margin) * limit`` counts as a limit violation.
    position_margin : float
        A joint beyond its range by more than this counts as a limit violation, rad.
    """

    obs_noise_std: float = 0.001
    occlusion: tuple[float, float] | None = None
    release_hold: float = 0.1
    settle: float = 1.5
    timeout_after: float = 3.0
    withdraw: float = 0.25
    velocity_margin: float = 0.05
    position_margin: float = 0.01


@dataclass
class EpisodeResult:
    """Outcome and logs of one episode. Arrays are sampled at the control period ``dt``."""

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


def run_episode(
    scene,
    motion,
    policy: Policy,
    *,
    config: EpisodeConfig = EpisodeConfig(),
    rng: int | np.random.Generator | None = 0,
    controller=None,
    on_step=None,
) -> EpisodeResult:
    """Run one closed-loop handover.

    Parameters
    ----------
    scene : HandoverScene
        The physics scene; it is reset here.
    motion : HumanMotion
        The human's scripted wrist movement (``motion.wrist(t)``, arrival time ``motion.t_end``).
    policy : Policy
        The robot's policy.
    config : EpisodeConfig
        Noise, occlusion, timing and limit settings.
    rng : int or Generator
        Seed of the observation noise.
    controller : JointTrajectoryController, optional
        Default: from the scene's limits, commands at most 85% of the velocity limits.
    on_step : callable, optional
        ``on_step(scene, obs)`` after every physics advance (e.g. to record video frames); it must
        not change the simulation state.

    Returns
    -------
    EpisodeResult
    """
    if not isinstance(policy, Policy):
        raise InvalidInputError(
            f"policy must have reset(q0=, dt=), act(obs) and declined; got {type(policy).__name__}"
        )
    from handover_sim.sim.controller import JointTrajectoryController

    rng = np.random.default_rng(rng)
    scene.reset()
    scene.set_wrist(np.asarray(motion.wrist(np.array([0.0]))[0], dtype=float))
    scene.place_cup_in_hand()  # the cup starts at rest in the hand at the motion's start
    dt = float(scene.control_dt)
    if controller is None:
        # 85% of the velocity limits: the servos overshoot a rate-limited command by a few percent
        controller = JointTrajectoryController.from_scene(scene, velocity_scale=0.85)
    q0 = scene.arm_qpos().copy()
    controller.reset(q0, 0.0)
    policy.reset(q0=q0, dt=dt)

    t_end_max = motion.t_end + config.timeout_after + config.settle + 0.5
    n_max = int(np.ceil(t_end_max / dt)) + 1
    vel_lim = np.asarray(scene.velocity_limits, dtype=float)
    jr = np.asarray(scene.joint_range, dtype=float)

    logs: dict[str, list] = {k: [] for k in (
        "t", "wrist_true", "wrist_obs", "q", "q_cmd", "gripper", "grasp_pos", "cup_grasp_pos",
        "policy_ms")}
    outcome, detail = None, ""
    t_close = t_release = grasp_error = None
    both_since: float | None = None
    max_vel_ratio = 0.0
    withdraw_from: np.ndarray | None = None
    warnings: dict[str, int] = {}

    for k in range(n_max):
        t = k * dt
        # --- the human
        p_wrist = np.asarray(motion.wrist(np.array([t]))[0], dtype=float)
        if t_release is not None:
            # withdraw the empty hand over 0.5 s
            s = min(1.0, (t - t_release) / 0.5)
            s = s * s * (3 - 2 * s)
            p_wrist = withdraw_from + np.array([config.withdraw * s, 0.0, 0.0])
        scene.set_wrist(p_wrist)
        y = p_wrist + config.obs_noise_std * rng.standard_normal(3)
        if config.occlusion is not None and config.occlusion[0] <= t < config.occlusion[1]:
            y = np.full(3, np.nan)

        # --- the robot's senses and decision
        left, right = scene.finger_cup_contacts()
        jac = scene.site_jacobian("grasp", rotation=True)
        obs = Observation(
            t=t, step=k, wrist=y, q=scene.arm_qpos().copy(), qd=scene.arm_qvel().copy(),
            grasp_pos=scene.site_pos("grasp").copy(), grasp_jac=jac[:3],
            fingers_on_cup=(bool(left), bool(right)),
            cup_released=t_release is not None,
            grasp_rot=scene.site_xmat("grasp"), grasp_jac_rot=jac[3:],
        )
        tic = time.perf_counter()
        action = policy.act(obs)
        logs["policy_ms"].append((time.perf_counter() - tic) * 1e3)
        cmd = controller.step(action.q_target, float(np.clip(action.gripper, 0.0, 1.0)))
        q_cmd, g = cmd.q, cmd.gripper
        if action.gripper > 0.5 and t_close is None:
            t_close = t
            grasp_error = float(np.linalg.norm(scene.site_pos("grasp") - scene.site_pos("cup_grasp")))
        scene.set_arm_target(q_cmd)
        scene.set_gripper(g)

        for name, v in (("t", t), ("wrist_true", p_wrist), ("wrist_obs", y), ("q", obs.q),
                        ("q_cmd", q_cmd), ("gripper", g), ("grasp_pos", obs.grasp_pos),
                        ("cup_grasp_pos", scene.site_pos("cup_grasp").copy())):
            logs[name].append(v)

        # --- physics
        scene.step_control()
        if on_step is not None:
            on_step(scene, obs)

        # --- checks after the step
        w = scene.warnings()
        if w:
            warnings = dict(w)
            outcome, detail = "physics_warning", ", ".join(f"{n}={c}" for n, c in w.items())
            break
        if scene.robot_human_contact():
            outcome, detail = "human_contact", f"at t={t + dt:.2f} s"
            break
        if scene.robot_table_contact():
            outcome, detail = "table_contact", f"at t={t + dt:.2f} s"
            break
        q_now, qd_now = scene.arm_qpos(), scene.arm_qvel()
        ratio = float(np.max(np.abs(qd_now) / vel_lim))
        max_vel_ratio = max(max_vel_ratio, ratio)
        if ratio > 1.0 + config.velocity_margin:
            j = int(np.argmax(np.abs(qd_now) / vel_lim))
            outcome, detail = "limit_violation", f"joint {j + 1} velocity {qd_now[j]:.3f} rad/s > {vel_lim[j]:.3f}"
            break
        below, above = q_now < jr[:, 0] - config.position_margin, q_now > jr[:, 1] + config.position_margin
        if below.any() or above.any():
            j = int(np.argmax(below | above))
            outcome, detail = "limit_violation", f"joint {j + 1} at {q_now[j]:.3f} rad outside {jr[j]}"
            break

        t_next = t + dt
        if t_release is None:
            left, right = scene.finger_cup_contacts()
            if left and right and g >= 0.5:  # held: both fingers on the cup, gripper closing
                both_since = t_next if both_since is None else both_since
                if t_next - both_since >= config.release_hold - 1e-9:
                    scene.release_cup()
                    t_release = t_next
                    withdraw_from = p_wrist.copy()
            else:
                both_since = None
            if t_release is None and policy.declined and t_next > motion.t_end + 0.5:
                outcome, detail = "declined", "the policy found the movement fits no learned phase"
                break
            if t_release is None and t_next > motion.t_end + config.timeout_after:
                outcome, detail = "timeout", f"no handover {config.timeout_after:.1f} s after the human arrived"
                break
        else:
            if not scene.cup_in_gripper():
                outcome, detail = "dropped", f"cup left the gripper {t_next - t_release:.2f} s after release"
                break
            if t_next - t_release >= config.settle:
                outcome, detail = "success", ""
                break
    else:  # pragma: no cover - the checks above end every episode before n_max
        outcome, detail = "timeout", "episode length exhausted"

    arr = {k: np.asarray(v, dtype=float) for k, v in logs.items()}
    return EpisodeResult(
        outcome=outcome, detail=detail, dt=dt, t=arr["t"], wrist_true=arr["wrist_true"],
        wrist_obs=arr["wrist_obs"], q=arr["q"], q_cmd=arr["q_cmd"], gripper=arr["gripper"],
        grasp_pos=arr["grasp_pos"], cup_grasp_pos=arr["cup_grasp_pos"], t_close=t_close,
        t_release=t_release, grasp_error=grasp_error, policy_ms=arr["policy_ms"],
        max_velocity_ratio=max_vel_ratio, limit_clips=int(controller.n_clipped_),
        warnings=warnings,
    )
