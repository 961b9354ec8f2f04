"""The bridge between the ProMP core and the simulator: interaction-ProMP handover policies.

An interaction ProMP is a ProMP over the handover DoFs in the house order: human wrist x, y, z
(world, m), then robot joints q1..q7 (rad), learned by EM from the demonstrations (Sec. IV-A.2 of
the paper; Maeda et al. 2014 for interaction ProMPs). During a handover the wrist is observed, the
phase of the movement is inferred from it (eq. 19-22), and the robot's joints are predicted as the
moment-matched mixture over phase samples (eq. 23-26).

Policies (all implement :class:`handover_sim.sim.episode.Policy`):

``OnlinePhasePolicy(mode="paper")``
    The paper's protocol: observe the wrist until it has moved ``observe_distance`` (50 cm), sample
    15 phases from p(alpha), predict once, execute. By default the 15 samples are refined by 4
    rounds of importance resampling around the phase posterior (``refine=4``, 15 samples per
    round; an addition to the paper, ``refine=0`` is its plain prior sampling).
``OnlinePhasePolicy(mode="continuous")``
    Predict again at every control step from the first ``start_distance`` (3 cm) of motion on
    (judged on 10-row means, so that sensor noise does not start it), with the incremental online
    predictor; the robot tracks the newest prediction. The first plan refines its 20 phase samples
    as the paper mode does, and every ``resample_every`` (10) steps they are drawn anew around the
    current posterior.
``TimeAlignedPolicy``
    The comparison of the paper's Fig. 7(a) (Maeda et al. [2]): conditioning with the test
    movement's *true* phase, which in reality needs the whole movement first. Run as an oracle
    upper bound, with the same 50 cm observation window as the paper mode.
``FixedPhasePolicy``
    The same ProMP conditioned with the mean training phase: what ignoring speed costs.

Every plan starts where the robot is: the commanded trajectory is the prediction plus the offset
(last command - prediction now), faded out by a minimum-jerk profile over ``blend_fraction`` (0.8)
of the predicted time to go (at least ``min_blend`` = 0.5 s); in continuous mode every re-plan's
offset decays exponentially (time constant ``replan_tau`` = 0.2 s). A start or re-plan never makes
the command jump, and the robot still converges onto the prediction. (Conditioning the robot DoFs on the
robot's state instead would tell the ProMP "this is a demo in which the robot has not moved yet",
which no demonstration shows, and distorts the predicted handover pose.) The gripper closes when the predicted phase has reached the handover
(posterior-mean phase >= ``close_phase``) and the grasp site is within ``close_tol`` of the cup as
estimated from the observed wrist (the wrist-to-cup offset is learned from the demonstrations).
Terminal correction (all policies alike, ``terminal_correction=True``): from the predicted phase
``correct_phase`` (0.85) on, the last centimetres between the grasp site and the cup estimate are
closed at up to ``correct_speed`` (0.15 m/s) by damped least squares on the grasp-site Jacobian, as a
practical handover controller would. The ProMP gives the reach, its timing and the approach
posture; with 21 demonstrations its predicted handover pose is a few centimetres off (the metrics
report it), which is more than the gripper tolerates. Before that, from predicted phase
``align_phase`` (0.6) on, only the error across the approach axis to the predicted handover place
(the newest wrist observation plus the displacement the predicted wrist path still has to go, plus
the learned offset) is corrected, so the gripper comes in lined up with the cup. The correction also turns the gripper toward
the demonstrations' grasp orientation (learned as ``InteractionModel.grasp_rotation``), and while
an open finger touches the cup (which the human holds), at any phase, the command leaves the plan
and backs off (touch reflex). The corrections reach only for a cup inside the region where the
demonstrations handed over (``InteractionModel.cup_box``); while the cup is elsewhere (a person who
stopped on the way) the robot waits 6 cm behind where the plan put the gripper.
``terminal_correction=False`` runs the pure ProMP. After the human
lets go, the robot carries the cup back toward its home posture.

A movement whose log evidence per observed coordinate is below the threshold calibrated on the
training demonstrations fits no learned phase: the policy declines and the robot stays at home.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from handover_sim.errors import HandoverSimError, InvalidInputError, UnknownNameError
from handover_sim.promp import ProMP
from handover_sim.sim.episode import Action, Observation

__all__ = [
    "WRIST_DIMS",
    "ROBOT_DIMS",
    "InteractionModel",
    "fit_interaction_model",
    "rotation_vector",
    "OnlinePhasePolicy",
    "TimeAlignedPolicy",
    "FixedPhasePolicy",
    "make_policy",
    "POLICY_NAMES",
]

WRIST_DIMS = (0, 1, 2)
ROBOT_DIMS = (3, 4, 5, 6, 7, 8, 9)
POLICY_NAMES = ("online-paper", "online-continuous", "time-aligned", "fixed-phase")
#: joint ranges of the KUKA iiwa 14 (rad), as in assets/iiwa14.xml; the terminal correction keeps
#: 0.05 rad away from them
IIWA_JOINT_RANGE = np.array([[-2.96706, 2.96706], [-2.0944, 2.0944], [-2.96706, 2.96706], [-2.0944, 2.0944],
                             [-2.96706, 2.96706], [-2.0944, 2.0944], [-3.05433, 3.05433]])


@dataclass
class InteractionModel:
    """An interaction ProMP plus what a policy needs to use it.

    Attributes
    ----------
    promp : ProMP
        Fitted over (wrist xyz, q1..q7).
    dt : float
        Time step of the demonstrations, s.
    cup_offset : ndarray, shape (3,)
        Mean (grasp point - wrist) at the end of the demonstrations, m: where the cup is, given the
        observed wrist.
    evidence_threshold : float
        Log evidence per observed coordinate below which a movement fits no learned phase.
    train_evidence : ndarray, shape (K,)
        The per-coordinate log evidence of each training demo's first ``observe_distance`` of
        wrist motion, from which the threshold was calibrated.
    observe_distance : float
        The observation window used in the calibration, m.
    grasp_rotation : ndarray, shape (3, 3), optional
        The grasp site's orientation at the end of the demonstrations (their mean, projected onto
        the rotations), which the terminal correction holds; None: position only.
    cup_box : ndarray, shape (3, 2), optional
        Where the demonstrations handed the cup over (per axis low, high; world, m), widened by
        ``box_margin``: the corrections reach only for a cup estimated inside it.
    """

    promp: ProMP
    dt: float
    cup_offset: np.ndarray
    evidence_threshold: float
    train_evidence: np.ndarray
    observe_distance: float
    grasp_rotation: np.ndarray | None = None
    cup_box: np.ndarray | None = None

    @property
    def mean_alpha(self) -> float:
        """Mean training phase parameter alpha (1/s)."""
        return float(np.mean(self.promp.alphas_[:, 0]))


def window_length(wrist: np.ndarray, distance: float) -> int | None:
    """Number of rows until the wrist is ``distance`` (m) from its first observed position.

    Parameters
    ----------
    wrist : ndarray, shape (T, 3)
        Observed wrist positions, NaN rows allowed.
    distance : float
        Displacement from the first observed row, m.

    Returns
    -------
    int or None
        The smallest m such that row m-1 is at least ``distance`` away, or None if never.
    """
    ok = np.all(np.isfinite(wrist), axis=1)
    if not ok.any():
        return None
    p0 = wrist[np.argmax(ok)]
    d = np.linalg.norm(wrist - p0, axis=1)
    hit = np.nonzero(ok & (d >= distance))[0]
    return int(hit[0]) + 1 if hit.size else None


def fit_interaction_model(
    trajectories: Sequence[np.ndarray],
    dt: float,
    *,
    cup_offsets: np.ndarray,
    n_basis: int = 20,
    method: str = "em",
    observe_distance: float = 0.5,
    evidence_margin: float = 1.0,
    n_samples: int = 15,
    rng: int | np.random.Generator = 0,
    cov_prior: float = 1e-3,
    noise_std: tuple[float, float] | None = (0.003, 0.003),
    max_iter: int = 100,
    phase_prior_scale: float = 1.0,
    refine: int = 4,
    grasp_rotations: np.ndarray | None = None,
    box_margin: float = 0.1,
    **promp_kwargs,
) -> InteractionModel:
    """Learn the interaction ProMP from demonstrations.

    Parameters
    ----------
    trajectories : sequence of ndarray, each (T_i, 10)
        Wrist xyz then q1..q7, sampled at ``dt`` from the human's start to the handover.
    dt : float
        Time step, s.
    cup_offsets : ndarray, shape (K, 3)
        Per demonstration, the cup grasp point minus the wrist at the handover, m.
    n_basis : int
        Basis functions per DoF.
    method : {"em", "lstsq"}
        Learning method of the ProMP core.
    observe_distance : float
        Wrist displacement (m) of the window used to calibrate the evidence threshold.
    evidence_margin : float
        The threshold is the lowest training value minus this many nats per coordinate. A training
        demo's own evidence is optimistic (it is in the training set); the margin leaves room for
        new movements of the same kind. With 1 nat, held-out handovers (about 0.1-0.2 nats below
        the training minimum) pass and a person walking sideways (about 2 nats below) is declined
        (tests/test_policy.py).
    n_samples : int
        Phase samples per round (of ``refine`` + 1) in the calibration (15, as the paper mode).
    rng : int or Generator
        Seed for the phase samples of the calibration.
    cov_prior : float
        Strength (pseudo-demos) of the isotropic prior on Sigma_w (see :class:`ProMP`). With 21
        demos and 200 weights the prior's isotropic part lets the observed wrist be explained by
        components uncorrelated with the robot, which blurs the robot's prediction: the core's
        default of 1 gave 3x the joint error of 1e-3 on a development demo set (seed 1; the
        LOOCV runs on seed 0).
    noise_std : (float, float) or None
        Fixed observation noise std of the wrist (m) and of the joints (rad); None learns it by EM.
        3 mm / 3 mrad instead of the 1 mm motion-capture noise: with a rank-deficient Sigma_w the
        exact noise over-fits the observed part; on the development set this gave +- 2 sigma
        coverage 0.93 (vs 0.57 with learned noise) at 0.06 rad joint RMS (vs 0.04).
    max_iter : int
        EM iterations at most.
    phase_prior_scale : float
        The learned phase prior's standard deviation is multiplied by this before phase samples
        are drawn from it (1 = the paper). The samples carry no prior weight (eq. 19, footnote 4),
        so a wider prior only spreads the samples: in leave-one-out the fastest and slowest
        demonstration lie outside the others' range of phases.
    refine : int
        Rounds of importance resampling of the phase in the calibration (see ``ProMP.predict``);
        use the policies' value, so that the threshold and the test evidence are estimated alike.
    grasp_rotations : ndarray, shape (K, 3, 3), optional
        Per demonstration, the grasp site's orientation at the handover (forward kinematics of the
        last taught joints); their mean rotation becomes ``InteractionModel.grasp_rotation``.
    box_margin : float
        Margin (m) around the demonstrations' handover places of ``InteractionModel.cup_box``.
    **promp_kwargs
        Passed to :class:`ProMP`.
    """
    trajectories = [np.asarray(x, dtype=float) for x in trajectories]
    for i, x in enumerate(trajectories):
        if x.ndim != 2 or x.shape[1] != 10:
            raise InvalidInputError(f"trajectory {i} must have shape (T, 10), got {x.shape}")
    cup_offsets = np.asarray(cup_offsets, dtype=float)
    if cup_offsets.shape != (len(trajectories), 3):
        raise InvalidInputError(f"cup_offsets must have shape ({len(trajectories)}, 3), got {cup_offsets.shape}")
    grasp_rotation = None
    if grasp_rotations is not None:
        R = np.asarray(grasp_rotations, dtype=float)
        if R.shape != (len(trajectories), 3, 3) or not np.all(np.isfinite(R)):
            raise InvalidInputError(f"grasp_rotations must be finite with shape ({len(trajectories)}, 3, 3), "
                                    f"got {R.shape}")
        U, _, Vt = np.linalg.svd(R.mean(axis=0))  # the rotation nearest the mean (Frobenius)
        grasp_rotation = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    places = np.array([x[-1, :3] for x in trajectories]) + cup_offsets  # cup at each handover
    rng = np.random.default_rng(rng)
    noise_var = None if noise_std is None else np.r_[[noise_std[0] ** 2] * 3, [noise_std[1] ** 2] * 7]
    promp = ProMP(10, n_basis=n_basis, cov_prior=cov_prior, noise_var=noise_var,
                  **promp_kwargs).fit(trajectories, dt, method=method, max_iter=max_iter)
    if phase_prior_scale <= 0:
        raise InvalidInputError(f"phase_prior_scale must be > 0, got {phase_prior_scale!r}")
    promp.Sigma_alpha_ = promp.Sigma_alpha_ * float(phase_prior_scale) ** 2
    ev = []
    for x in trajectories:
        m = window_length(x[:, :3], observe_distance) or x.shape[0]
        pred = promp.predict(x[:m, :3], dt, dims=list(WRIST_DIMS), n_samples=n_samples, rng=rng,
                             refine=refine, return_var=False, out_dims=[0], steps=[0])  # evidence only
        ev.append(pred.log_evidence / (3 * m))
    ev = np.asarray(ev)
    return InteractionModel(
        promp=promp, dt=float(dt), cup_offset=cup_offsets.mean(axis=0),
        evidence_threshold=float(ev.min() - evidence_margin), train_evidence=ev,
        observe_distance=float(observe_distance), grasp_rotation=grasp_rotation,
        cup_box=np.column_stack([places.min(axis=0) - box_margin, places.max(axis=0) + box_margin]),
    )


def rotation_vector(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, rad) of a rotation matrix R (3, 3): the log map."""
    R = np.asarray(R, dtype=float)
    r = R.tolist()  # scalar math: this runs at the control rate
    c = min(1.0, max(-1.0, (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]]) * 0.5  # sin(th) axis
    if th < 1e-6:
        return v
    if math.pi - th < 1e-4:  # near a half turn sin(th) ~ 0: the axis from R + I = 2 a a^T
        B = R + np.eye(3)
        a = B[:, int(np.argmax(np.diag(B)))]
        a = a / np.linalg.norm(a)
        return th * (a if a @ v >= 0 else -a)
    return v * (th / math.sin(th))


class _ProMPPolicy:
    """Shared machinery: observe, decide, execute a plan, close, carry the cup away.

    Subclasses decide when and how to plan (:meth:`_maybe_plan`).

    Parameters
    ----------
    model : InteractionModel
    observe_distance : float
        Wrist displacement (m) at which a plan-once policy decides (the paper's 50 cm).
    n_samples : int
        Phase samples alpha_j drawn from p(alpha) (15 in the paper).
    close_phase, close_tol : float
        The gripper closes once the posterior-mean phase is >= ``close_phase`` and the grasp site
        is within ``close_tol`` (m) of the cup estimate.
    min_blend, blend_fraction, replan_tau : float
        Start blending: the offset between the robot's command and a new plan fades out by
        minimum jerk over max(``min_blend``, ``blend_fraction`` x time to go) s; at re-plans it
        decays exponentially with time constant ``replan_tau`` s.
    retreat_time, hold_after_release : float
        After the release: hold ``hold_after_release`` s, then carry the cup back to the home
        posture in ``retreat_time`` s.
    terminal_correction, correct_phase, align_phase, correct_speed, approach_axis, approach_back,
    max_correction, hold_orientation, correct_angular_speed, rotation_weight : see :meth:`_correct`
        (``align_phase`` >= ``correct_phase`` switches the early alignment off).
    joint_range : ndarray (7, 2), optional
        Joint ranges (rad) the correction keeps 0.05 rad away from; default the iiwa's.
    cup_window : int
        Observed rows averaged for the cup estimate.
    refine, refine_floor : int, float
        Importance resampling of the phase (an addition to the paper, whose ``refine=0`` samples
        the prior only): plan-once policies predict with ``ProMP.predict(refine=4,
        refine_floor=0.3)``, i.e. 4 more rounds of ``n_samples`` phases drawn around the last
        round's posterior; the continuous mode resamples its online predictor that way every
        ``resample_every`` steps. After 50 cm the phase likelihood is about 5 % of alpha wide
        (``scripts/phase_likelihood.py``), finer than 15 prior samples resolve, and the prior's
        samples rarely reach movements faster or slower than every demonstration; in the seed-0
        LOOCV the paper mode's median alpha error is 2.0 % with prior samples, 1.4 % refined.
    rng : int or Generator
        Seed of the phase samples.
    """

    name = "promp"

    def __init__(
        self,
        model: InteractionModel,
        *,
        observe_distance: float = 0.5,
        n_samples: int = 15,
        close_phase: float = 0.99,
        close_tol: float = 0.02,
        min_blend: float = 0.5,
        blend_fraction: float = 0.8,
        replan_tau: float = 0.2,
        retreat_time: float = 2.0,
        hold_after_release: float = 0.3,
        terminal_correction: bool = True,
        correct_phase: float = 0.85,
        correct_speed: float = 0.15,
        approach_axis: tuple[float, float, float] = (1.0, 0.0, 0.0),
        approach_back: float = 0.06,
        max_correction: float = 1.5,
        align_phase: float = 0.6,
        hold_orientation: bool = True,
        correct_angular_speed: float = 0.5,
        rotation_weight: float = 0.1,
        joint_range: np.ndarray | None = None,
        cup_window: int = 10,
        refine: int = 4,
        refine_floor: float = 0.3,
        rng: int | np.random.Generator = 0,
    ):
        self.model = model
        if not isinstance(refine, (int, np.integer)) or refine < 0:
            raise InvalidInputError(f"refine must be an int >= 0 rounds, got {refine!r}")
        self.refine = int(refine)
        self.refine_floor = float(refine_floor)
        self.observe_distance = float(observe_distance)
        self.n_samples = int(n_samples)
        self.close_phase = float(close_phase)
        self.close_tol = float(close_tol)
        self.min_blend = float(min_blend)
        self.blend_fraction = float(blend_fraction)
        self.replan_tau = float(replan_tau)
        self.retreat_time = float(retreat_time)
        self.hold_after_release = float(hold_after_release)
        self.terminal_correction = bool(terminal_correction)
        self.correct_phase = float(correct_phase)
        self.correct_speed = float(correct_speed)
        ax = np.asarray(approach_axis, dtype=float)
        self.approach_axis = ax / np.linalg.norm(ax)
        self.approach_back = float(approach_back)
        self.max_correction = float(max_correction)
        self.align_phase = float(align_phase)
        self.hold_orientation = bool(hold_orientation)
        self.correct_angular_speed = float(correct_angular_speed)
        self.rotation_weight = float(rotation_weight)
        self.cup_window = int(cup_window)
        self.joint_range = IIWA_JOINT_RANGE if joint_range is None else np.asarray(joint_range, dtype=float)
        # the correction keeps 0.05 rad away from the ends of the joint range
        self._lo, self._hi = self.joint_range[:, 0] + 0.05, self.joint_range[:, 1] - 0.05
        self._seed = rng
        self._declined = False

    # --- Policy protocol ------------------------------------------------------------------
    def reset(self, *, q0: np.ndarray, dt: float) -> None:
        if abs(dt - self.model.dt) > 1e-12:
            raise InvalidInputError(f"control dt {dt} s differs from the model's dt {self.model.dt} s")
        self.rng = np.random.default_rng(self._seed)
        self.q0 = np.array(q0, dtype=float)
        self.dt = float(dt)
        self.q_last = self.q0.copy()
        self.wrist_rows: list[np.ndarray] = []
        self._p0: np.ndarray | None = None  # first observed wrist position
        self._max_disp = 0.0  # largest displacement from it so far, m
        self._reached: dict[float, int] = {}  # distance -> rows observed when first reached
        self._n_finite = 0  # finite wrist coordinates observed so far
        self.plan = None  # Prediction
        self.replanning = False
        self.decision = None  # dict written at the first plan
        self.closed = False
        self.t_release = None
        self.q_release = None
        self._declined = False
        self.n_plans = 0
        self.q_corr = np.zeros_like(self.q0)
        self.correction_start_error = None  # |cup - grasp| (m) when the terminal correction began
        self.wrist_path = None  # (T, 3) predicted wrist path (m), from the last plan that has it
        self._waited_back = 0.0  # how far (m) the gripper has backed off while the cup was out of reach
        self.history: list[tuple[float, np.ndarray, np.ndarray]] = []  # (t, phase_samples, weights)

    @property
    def declined(self) -> bool:
        return self._declined

    def act(self, obs: Observation) -> Action:
        self._observe(np.asarray(obs.wrist, dtype=float))
        if obs.cup_released:
            return self._carry(obs)
        if not self._declined and not self.closed:
            self._maybe_plan(obs)
        if self.plan is None or self._declined:
            q = self.q0
        else:
            k = min(obs.step + 1, self.plan.mean.shape[0] - 1)
            q = self.plan.mean[k, 3:10] + self._blend(obs.t + self.dt) * self.plan_offset
            if self.terminal_correction and not self.closed:
                if any(obs.fingers_on_cup):
                    self._back_off(obs, q)
                else:
                    self._correct(obs, k)
            q = q + self.q_corr
            if not self.closed and self._ready_to_close(obs, k):
                self.closed = True
            if self.closed:
                q = self.q_last  # hold where the gripper closed
        # a plan may leave the joint range (the controller would clip it); keep the command, and
        # so the terminal correction's reference, feasible
        self.q_last = np.clip(np.asarray(q, dtype=float), self.joint_range[:, 0] + 0.01,
                              self.joint_range[:, 1] - 0.01)
        return Action(q_target=self.q_last.copy(), gripper=1.0 if self.closed else 0.0)

    # --- pieces ---------------------------------------------------------------------------
    def _observed(self) -> np.ndarray:
        return np.asarray(self.wrist_rows)

    def _observe(self, y: np.ndarray) -> None:
        """Append one wrist row and update the running displacement (O(1) per step)."""
        self.wrist_rows.append(y)
        finite = np.isfinite(y)
        self._n_finite += int(finite.sum())
        if finite.all():
            if self._p0 is None:
                self._p0 = y
            self._max_disp = max(self._max_disp, float(np.linalg.norm(y - self._p0)))

    def _displacement_reached(self, distance: float) -> int | None:
        """Rows observed when the wrist first was ``distance`` (m) from its first observed position
        (as :func:`window_length` of all rows so far), or None."""
        if distance not in self._reached and self._max_disp >= distance:
            self._reached[distance] = len(self.wrist_rows)
        return self._reached.get(distance)

    def _cup_estimate(self) -> np.ndarray | None:
        """Cup position from the observed wrist: the mean of the last ``cup_window`` observed rows
        (0.1 s: near the handover the wrist is almost still, and averaging divides the sensor noise
        by about 3) plus the learned wrist-to-cup offset."""
        rows = np.array(self.wrist_rows[-self.cup_window:])
        ok = np.isfinite(rows.sum(axis=1))  # rows without NaN were observed
        if ok.all():
            return rows.mean(axis=0) + self.model.cup_offset
        if not ok.any():
            return None
        return rows[ok].mean(axis=0) + self.model.cup_offset

    def _in_reach(self, cup: np.ndarray) -> bool:
        """Whether a cup position lies where the demonstrations handed over (``cup_box``): a cup
        still far away (a person who stopped mid-way) is not chased; the robot waits."""
        box = self.model.cup_box
        return box is None or bool(np.all((cup >= box[:, 0]) & (cup <= box[:, 1])))

    def _predicted_handover_cup(self, step: int) -> np.ndarray | None:
        """Where the cup will be at the handover: the newest observed wrist plus the displacement
        the predicted wrist path still has to go from this step to its end, plus the learned
        offset (the observation corrects the prediction's offset; the prediction, how far the
        person still moves). None before a plan with a wrist path or without an observed row."""
        if self.wrist_path is None or not self.wrist_rows:
            return None
        y = self.wrist_rows[-1]
        if not math.isfinite(float(y.sum())):
            return None
        path = self.wrist_path
        return y + (path[-1] - path[min(step, path.shape[0] - 1)]) + self.model.cup_offset

    def _correct(self, obs: Observation, k: int) -> None:
        """Terminal correction: near the handover, move the grasp site toward the observed cup.

        From the predicted phase ``correct_phase`` on, the remaining Cartesian error (cup estimate
        - grasp site) is closed at most ``correct_speed`` m/s by damped least squares on the grasp
        Jacobian; the joint correction accumulates on top of the ProMP plan (at most
        ``max_correction`` rad per joint). While the lateral error is large the target lies up to
        ``approach_back`` (6 cm, the demonstrations' pre-grasp) behind the cup along
        ``approach_axis`` (world +x, the robot-to-human direction). Earlier, from ``align_phase``
        on, only the error across the approach axis to the predicted handover place
        (:meth:`_predicted_handover_cup`) is closed, at the same speed. While an open finger touches
        the cup (tactile), :meth:`_back_off` runs instead, at any phase.
        With ``hold_orientation`` (and a model that learned ``grasp_rotation``) the grasp site's
        orientation is steered to the demonstrations' at the same time (at most
        ``correct_angular_speed`` rad/s, weighted ``rotation_weight`` m/rad against the position):
        a position-only correction moves the wrist joints first (the smallest joint motion) and
        turns the gripper away from the cup.
        """
        z = self.plan.z_mean[k]
        if z < min(self.correct_phase, self.align_phase):
            return
        ax = self.approach_axis
        step_max = self.correct_speed * self.dt
        if z < self.correct_phase:
            # early alignment: only the error across the approach axis to where the cup will be
            # (the cup is still moving), so the gripper lines up before it gets there (sideways
            # moves do not push the cup)
            cup = self._predicted_handover_cup(obs.step)
            if cup is None or not self._in_reach(cup):
                return
            err = cup - np.asarray(obs.grasp_pos, dtype=float)
            err = err - (err @ ax) * ax
        else:
            cup = self._cup_estimate()
            if cup is None:
                return
            if not self._in_reach(cup):
                # the person has not brought the cup yet (stopped on the way): wait
                # ``approach_back`` behind where the plan put the gripper, out of the hand's way
                if self._waited_back < self.approach_back:
                    step = min(step_max, self.approach_back - self._waited_back)
                    self._waited_back += step
                    self.q_corr = np.clip(self.q_corr + self._dls_step(obs, -step * ax),
                                          -self.max_correction, self.max_correction)
                return
            err = cup - np.asarray(obs.grasp_pos, dtype=float)
            lateral = err - (err @ ax) * ax
            if self.correction_start_error is None:
                self.correction_start_error = float(np.linalg.norm(err))
            # aim behind the cup along the approach axis while the lateral error is large, so the
            # fingers slide around the cup instead of pushing it
            err = err - min(self.approach_back, 3.0 * float(np.linalg.norm(lateral))) * ax
        n = float(np.linalg.norm(err))
        if n > step_max:
            err = err * (step_max / n)
        self.q_corr = np.clip(self.q_corr + self._dls_step(obs, err), -self.max_correction, self.max_correction)

    def _back_off(self, obs: Observation, q_plan: np.ndarray) -> None:
        """Touch reflex: an open finger presses on the cup, which the human holds. Whatever the
        phase, the command stops following the plan and moves the grasp site back along the
        approach axis at ``correct_speed``; the correction absorbs the difference to the plan, so
        the command stays continuous when the plan resumes, and the terminal correction re-aligns
        from there."""
        dq = self._dls_step(obs, -self.correct_speed * self.dt * self.approach_axis)
        q = self.q_last + dq
        self.q_corr = np.clip(q - q_plan, -self.max_correction, self.max_correction)

    def _dls_step(self, obs: Observation, err: np.ndarray) -> np.ndarray:
        """Joint step (7,) that moves the grasp site by ``err`` (3,), m, by damped least squares,
        turning it toward the learned grasp orientation too (``hold_orientation``), with joints
        at their limits left out."""
        J = np.asarray(obs.grasp_jac, dtype=float)
        R_goal = self.model.grasp_rotation
        if self.hold_orientation and R_goal is not None and obs.grasp_rot is not None \
                and obs.grasp_jac_rot is not None:
            w = rotation_vector(R_goal @ np.asarray(obs.grasp_rot, dtype=float).T)  # world frame
            n = math.sqrt(float(w @ w))
            w_max = self.correct_angular_speed * self.dt
            if n > w_max:
                w = w * (w_max / n)
            J = np.concatenate((J, self.rotation_weight * np.asarray(obs.grasp_jac_rot, dtype=float)))
            err = np.concatenate((err, self.rotation_weight * w))
        dq = self._dls(J, err)
        q_new = self.q_last + dq
        stuck = ((q_new < self._lo) & (dq < 0)) | ((q_new > self._hi) & (dq > 0))
        if stuck.any():  # leave joints at their limits out of the correction
            J = J.copy()
            J[:, stuck] = 0.0
            dq = self._dls(J, err)
        return dq

    @staticmethod
    def _dls(J: np.ndarray, err: np.ndarray) -> np.ndarray:
        """J^T (J J^T + 1e-4 I)^-1 err: the damped least-squares joint step."""
        A = J @ J.T
        A.flat[:: A.shape[0] + 1] += 1e-4
        return J.T @ np.linalg.solve(A, err)

    def _ready_to_close(self, obs: Observation, k: int) -> bool:
        if self.plan.z_mean[k] < self.close_phase:
            return False
        cup = self._cup_estimate()
        return cup is not None and float(np.linalg.norm(obs.grasp_pos - cup)) <= self.close_tol

    def _record_decision(self, obs: Observation, pred) -> None:
        if self.decision is None:
            self.decision = {
                "t": obs.t,
                "step": obs.step,
                "alpha_mean": float(pred.alpha_mean[0]),
                "log_evidence_per_coord": self._evidence_per_coord(pred),
                "prediction": pred,
            }

    def _accept(self, obs: Observation, pred) -> None:
        # start from the robot's command: the plan is offset by (last command without the terminal
        # correction, which is added separately - plan now), and the
        # offset fades out with a minimum-jerk profile until the predicted arrival, so a start or
        # re-plan never makes the command jump.
        k = min(obs.step, pred.mean.shape[0] - 1)
        self.plan_offset = (self.q_last - self.q_corr) - pred.mean[k, 3:10]
        if np.all(np.isfinite(pred.mean[:, :3])):  # plans of the robot DoFs only keep the last one
            self.wrist_path = pred.mean[:, :3].copy()
        self.plan_t0 = obs.t
        self.plan_t1 = obs.t + max(self.min_blend, self.blend_fraction * (pred.duration - obs.t))
        # a re-plan (continuous mode) fades its offset exponentially instead: restarting the
        # minimum-jerk fade at every step would never let the offset decay
        self.replanning = self.plan is not None
        self.plan = pred
        self.n_plans += 1
        self.history.append((obs.t, pred.phase_samples[:, 0].copy(), pred.weights.copy()))

    def _blend(self, t: float) -> float:
        """Weight of the start offset at time t: 1 at the plan's start, 0 from ``plan_t1`` on."""
        if self.replanning:
            return float(np.exp(-(t - self.plan_t0) / self.replan_tau))
        s = float(np.clip((t - self.plan_t0) / (self.plan_t1 - self.plan_t0), 0.0, 1.0))
        return 1.0 - s * s * s * (10 - 15 * s + 6 * s * s)

    def _evidence_per_coord(self, pred) -> float:
        """Log evidence per observed (finite) wrist coordinate: occluded rows do not count."""
        n = self._n_finite if pred.n_observed == len(self.wrist_rows) else int(
            np.isfinite(self._observed()[: pred.n_observed]).sum())
        return float(pred.log_evidence / max(1, n))

    def _check_evidence(self, pred) -> bool:
        per = self._evidence_per_coord(pred)
        if per < self.model.evidence_threshold:
            self._declined = True
        return not self._declined

    def _carry(self, obs: Observation) -> Action:
        if self.t_release is None:
            self.t_release = obs.t
            self.q_release = self.q_last.copy()
        s = (obs.t - self.t_release - self.hold_after_release) / self.retreat_time
        s = float(np.clip(s, 0.0, 1.0))
        s = s * s * s * (10 - 15 * s + 6 * s * s)  # minimum jerk
        self.q_last = self.q_release + s * (self.q0 - self.q_release)
        return Action(q_target=self.q_last.copy(), gripper=1.0)

    def _maybe_plan(self, obs: Observation) -> None:  # pragma: no cover - abstract
        raise NotImplementedError


class _PlanOncePolicy(_ProMPPolicy):
    """Observe ``observe_distance`` of wrist motion, predict once (with ``alpha`` if given)."""

    def _alpha(self):
        return None

    def _maybe_plan(self, obs: Observation) -> None:
        if self.plan is not None:
            return
        m = self._displacement_reached(self.observe_distance)
        if m is None:
            return
        pred = self.model.promp.predict(
            self._observed(), self.dt, dims=list(WRIST_DIMS), n_samples=self.n_samples,
            rng=self.rng, alpha=self._alpha(), refine=self.refine, refine_floor=self.refine_floor,
        )
        self._record_decision(obs, pred)
        if self._alpha() is None and not self._check_evidence(pred):
            return
        self._accept(obs, pred)


class OnlinePhasePolicy(_PlanOncePolicy):
    """Online phase estimation from the wrist (the paper's method).

    Parameters
    ----------
    model : InteractionModel
    mode : {"paper", "continuous"}
        ``paper``: observe ``observe_distance`` (0.5 m), sample ``n_samples`` (15) phases, predict
        once. ``continuous``: from ``start_distance`` (0.03 m) on, update the online predictor and
        predict again at every control step.
    start_distance : float
        Continuous mode: wrist displacement (m) after which the robot starts to move.
    **kwargs
        See :class:`_ProMPPolicy` (``observe_distance``, ``n_samples``, ``close_phase``,
        ``close_tol``, ``min_blend``, ``blend_fraction``, ``rng``).
    """

    MODES = ("paper", "continuous")

    def __init__(self, model: InteractionModel, *, mode: str = "paper", start_distance: float = 0.03,
                 resample_every: int = 10, min_resample_floor: float = 0.03, **kwargs):
        if mode not in self.MODES:
            raise UnknownNameError("policy mode", mode, self.MODES)
        if mode == "continuous":
            kwargs.setdefault("n_samples", 50)
        super().__init__(model, **kwargs)
        self.mode = mode
        self.start_distance = float(start_distance)
        if not isinstance(resample_every, (int, np.integer)) or resample_every < 1:
            raise InvalidInputError(f"resample_every must be an int >= 1 steps, got {resample_every!r}")
        self.resample_every = int(resample_every)
        self.min_resample_floor = float(min_resample_floor)
        self.name = f"online-{mode}"

    def reset(self, *, q0: np.ndarray, dt: float) -> None:
        super().reset(q0=q0, dt=dt)
        self.online = None
        self._frozen = False
        self.n_resamples = 0
        self._resampled_at = 0
        self._start_ref = None  # mean of the first observed rows, m
        self._start_rows: list[np.ndarray] = []  # finite rows seen before the start
        self._start_scanned = 0  # rows of wrist_rows looked at for them
        if self.mode == "continuous":
            self.online = self.model.promp.online(dims=list(WRIST_DIMS), n_samples=self.n_samples,
                                                  rng=self.rng)

    def _started(self) -> bool:
        """Whether the person has moved ``start_distance``, judged on the mean of the last
        ``cup_window`` observed rows against the mean of the first ones: on single rows, 1 cm
        sensor noise alone reaches 3 cm within a few steps, and the first plan (and its evidence
        check) would rest on a handful of noisy rows."""
        rows = self._start_rows  # the finite rows so far, scanned once each
        for y in self.wrist_rows[self._start_scanned:]:
            if math.isfinite(float(y.sum())):
                rows.append(y)
        self._start_scanned = len(self.wrist_rows)
        w = self.cup_window
        if len(rows) < 2 * w:
            return False
        if self._start_ref is None:
            self._start_ref = np.mean(rows[:w], axis=0)
        return float(np.linalg.norm(np.mean(rows[-w:], axis=0) - self._start_ref)) >= self.start_distance

    def _maybe_resample(self) -> None:
        """Continuous mode: every ``resample_every`` steps after the start, draw the phase samples
        anew around the current posterior (importance resampling, see ``refine``) and take the
        rows seen so far in at once; the spread floor halves each time down to
        ``min_resample_floor`` (fractions of the prior's std)."""
        if not self.refine or self.online.n_observed - self._resampled_at < self.resample_every:
            return
        self._resample()

    def _resample(self) -> None:
        promp = self.model.promp
        floor = max(self.refine_floor / 2 ** self.n_resamples, self.min_resample_floor)
        prop = promp.proposal_from(self.online, min_std=floor)
        self.online = promp.online(dims=list(WRIST_DIMS), n_samples=self.n_samples, rng=self.rng,
                                   proposal=prop, observed=self._observed())
        self.n_resamples += 1
        self._resampled_at = self.online.n_observed
        if self.terminal_correction and self.align_phase < self.correct_phase:
            # the re-plans predict the robot DoFs only; refresh the predicted wrist path here
            self.wrist_path = self.online.predict(out_dims=list(WRIST_DIMS),
                                                  return_var=False).mean[:, :3].copy()

    def _maybe_plan(self, obs: Observation) -> None:
        if self.mode == "paper":
            return super()._maybe_plan(obs)
        if self._frozen:
            return
        try:
            self.online.update(np.asarray(obs.wrist, dtype=float))
        except HandoverSimError:
            # the observation outlasts every sampled duration: the movement is over, keep the plan
            self._freeze()
            return
        if self.plan is None and not self._started():
            return
        if self.plan is None:
            # the first plan (and its evidence check, calibrated on refined samples) uses refined
            # samples too: ``refine`` rounds on the rows so far, as the paper mode does
            for _ in range(self.refine):
                self._resample()
            self._resampled_at = self.online.n_observed
        else:
            self._maybe_resample()
        at_decision = self.decision is None and self._displacement_reached(self.observe_distance) is not None
        if at_decision or self.plan is None:
            pred = self.online.predict(out_dims=None if at_decision else list(ROBOT_DIMS), return_var=True)
        else:
            # a re-plan is used for one step (rows k and k + 1) before the next replaces it: only
            # those rows are computed (the other rows of pred.mean are NaN; see full_plan)
            k = obs.step
            pred = self.online.predict(out_dims=list(ROBOT_DIMS), return_var=False, horizon=k + 2,
                                       steps=[k, k + 1])
        if self.plan is None and not self._check_evidence(pred):
            return
        if at_decision:
            self._record_decision(obs, pred)
        self._accept(obs, pred)
        if pred.z_mean[min(obs.step, pred.z_mean.shape[0] - 1)] >= 1.0 - 1e-9:
            self._freeze()

    def _freeze(self) -> None:
        """No more re-plans: the plan is kept for the rest of the approach, so it needs all rows."""
        self._frozen = True
        if self.plan is not None:
            self.plan = self.full_plan()

    def full_plan(self):
        """The current plan with all its rows (a continuous-mode re-plan computes only the two it
        uses; this predicts the rest from the same posterior), or None before the first plan."""
        if self.plan is None or self.online is None or np.all(np.isfinite(self.plan.mean[:, 3:10])):
            return self.plan
        return self.online.predict(out_dims=list(ROBOT_DIMS), return_var=False)


class TimeAlignedPolicy(_PlanOncePolicy):
    """Oracle: conditions with the test movement's true phase ``alpha_true`` (1/s).

    The time-aligned conditioning of Maeda et al. [2] needs the whole movement to align it; here
    the true phase is simply handed over, which is an upper bound of what alignment can give.
    """

    name = "time-aligned"

    def __init__(self, model: InteractionModel, *, alpha_true: float, **kwargs):
        super().__init__(model, **kwargs)
        self.alpha_true = float(alpha_true)

    def _alpha(self):
        return self.alpha_true


class FixedPhasePolicy(_PlanOncePolicy):
    """Conditions with the mean training phase, ignoring the speed of the test movement."""

    name = "fixed-phase"

    def _alpha(self):
        return self.model.mean_alpha


def make_policy(name: str, model: InteractionModel, *, alpha_true: float | None = None,
                rng: int | np.random.Generator = 0, **kwargs) -> _ProMPPolicy:
    """A policy by name (one of :data:`POLICY_NAMES`); ``alpha_true`` is needed by "time-aligned"."""
    if name == "online-paper":
        return OnlinePhasePolicy(model, mode="paper", rng=rng, **kwargs)
    if name == "online-continuous":
        return OnlinePhasePolicy(model, mode="continuous", rng=rng, **kwargs)
    if name == "time-aligned":
        if alpha_true is None:
            raise InvalidInputError("the time-aligned oracle needs alpha_true (1 / true duration)")
        return TimeAlignedPolicy(model, alpha_true=alpha_true, rng=rng, **kwargs)
    if name == "fixed-phase":
        return FixedPhasePolicy(model, rng=rng, **kwargs)
    raise UnknownNameError("policy", name, POLICY_NAMES)
