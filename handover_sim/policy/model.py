"""The interaction model: an interaction ProMP over the handover DoFs plus what a policy needs.

An interaction ProMP is a ProMP over the handover DoFs in the house order: human wrist x, y, z
(world, m), then robot joints q1..q7 (rad), learned by EM from the demonstrations (Sec. IV-A.2 of
the paper; Maeda et al. 2014 for interaction ProMPs). During a handover the wrist is observed, the
phase of the movement is inferred from it (eq. 19-22), and the robot's DoFs are predicted as the
moment-matched mixture over phase samples (eq. 23-26).

Two representations of the robot (:data:`REPRESENTATIONS`):

``joint`` (the paper's)
    DoFs 3-9 are the joints q1..q7; the policy commands the predicted joints.
``task``
    The ProMP also carries the grasp site's pose, DoFs 10-15 (:data:`POSE_DIMS`): grasp-site
    position (world, m) at 10-12 and orientation at 13-15, the rotation vector (rad, world) of
    ``R R_ref^T`` with ``R_ref`` the demonstrations' mean grasp orientation at the handover
    (:attr:`InteractionModel.grasp_rotation`). The pose DoFs are forward kinematics of the taught
    joints (:func:`task_trajectory`); all 16 DoFs are learned jointly by the same EM, and the
    joints 3-9 stay in the model as the approach posture. The map from the wrist to where the
    grasp site must be is close to rigid (the cup hangs in the hand), while the map from the
    handover place to seven joint angles is nonlinear across the handover region. The policy
    follows the predicted pose by differential IK (:mod:`handover_sim.policy.execution`).

The observation model of inference (the noise the ProMP assumes per DoF and the strength of its
Sigma_w prior) is learned from the training demos by the core's calibration
(:mod:`handover_sim.promp.calibrate`), set up for how the policies use the model: held-out demos
are observed on the wrist only (prefixes from the paper mode's decision point, ``observe_distance``
of wrist motion, to the final approach, :func:`calibration_fractions`: the continuous mode re-plans
on every longer prefix and closes the gripper at the end); the wrist noise and the
prior strength are chosen for the held-out error of the robot DoFs' predicted mean (the robot
executes the mean: ``criterion="mean"``), and each robot DoF's noise, which sets the width of its
predicted band, for the log score of its own entries. The values set by hand before
(:data:`HAND_SET_NOISE_STD`, :data:`HAND_SET_COV_PRIOR`, per DoF by :func:`observation_noise_var`)
stay available for comparison: ``fit_interaction_model(..., noise_std=HAND_SET_NOISE_STD,
cov_prior=HAND_SET_COV_PRIOR)``.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Callable, Sequence

import numpy as np

from handover_sim._rng import check_random_state
from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.geometry import so3_exp, so3_log
from handover_sim.promp import ProMP
from handover_sim.policy.wrist import window_length

__all__ = ["WRIST_DIMS", "ROBOT_DIMS", "POSE_POS_DIMS", "POSE_ROT_DIMS", "POSE_DIMS", "REPRESENTATIONS",
           "check_representation", "robot_dims", "observation_noise_var", "task_trajectory",
           "InteractionModel", "fit_interaction_model", "HAND_SET_NOISE_STD", "HAND_SET_COV_PRIOR",
           "calibration_fractions"]

WRIST_DIMS = (0, 1, 2)
ROBOT_DIMS = (3, 4, 5, 6, 7, 8, 9)
#: task representation: grasp-site position (world, m) and orientation (rotation vector, rad)
POSE_POS_DIMS = (10, 11, 12)
POSE_ROT_DIMS = (13, 14, 15)
POSE_DIMS = POSE_POS_DIMS + POSE_ROT_DIMS
#: what the robot DoFs of the interaction ProMP are: "joint" = q1..q7 (rad); "task" = q1..q7 and
#: the grasp-site pose
REPRESENTATIONS = ("joint", "task")
#: the observation model set by hand before it was calibrated (wrist m, joints rad; pseudo-demos)
HAND_SET_NOISE_STD = (0.003, 0.003)
HAND_SET_COV_PRIOR = 1e-3
#: held-out demos (evenly spaced) of the calibration: each scores 3 prefixes of 13 robot DoFs, and
#: the fit is repeated for every cross-validation fold, so 10 rather than the core's 20
CALIBRATION_FOLDS = 10
CALIBRATION_CRITERION = "mean"
#: phase grid points per held-out demo in the calibration: the policies sample 15-20 phases and
#: refine them (`policy.phase`), so 24 rather than the core's 50 (`ProMP.predict`'s default)
CALIBRATION_GRID = 24
#: the calibration's search (see `handover_sim.promp.calibrate`): "climb" stops at a local optimum of
#: the wrist-noise profile on some folds (3-6 mm where "sweep" finds 1-2 mm, 5 of 88 folds of seeds
#: 0-3), but "sweep" costs 1.5x the evaluations and changed no closed-loop outcome at 22 demos (README)
CALIBRATION_SEARCH = "climb"
#: the refit of the weights at the calibrated noise itself, not the core's default search over multiples
#: of it (`ProMP.fit(calibrate_refit=)`): the search was measured on 2-D movements (README), not on the
#: handover, whose tables are of this refit
CALIBRATION_REFIT = "calibrated"
#: observed fraction of the last held-out prefix of the calibration (:func:`calibration_fractions`):
#: the rest, the last 5 % of the approach, is where the continuous mode closes the gripper
LAST_PREFIX = 0.95


def check_representation(name) -> str:
    """``name`` if it is one of :data:`REPRESENTATIONS`, else :class:`UnknownNameError` listing them."""
    if name not in REPRESENTATIONS:
        raise UnknownNameError("representation", name, REPRESENTATIONS)
    return str(name)


def robot_dims(representation: str) -> tuple[int, ...]:
    """The robot DoFs of the interaction ProMP (the policies predict these) in ``representation``."""
    return ROBOT_DIMS if check_representation(representation) == "joint" else ROBOT_DIMS + POSE_DIMS


def observation_noise_var(representation: str, noise_std: tuple[float, float] | None) -> np.ndarray | None:
    """The fixed observation noise variance per DoF of the interaction ProMP, shape (D,), or None
    (learned by EM).

    ``noise_std`` = (wrist std m, joint std rad). The task representation's pose DoFs take the same
    values, with no constant of their own: the grasp-site position the wrist's (m), the rotation
    vector the joints' (rad).
    """
    if noise_std is None:
        return None
    pos, ang = float(noise_std[0]), float(noise_std[1])
    var = [pos ** 2] * 3 + [ang ** 2] * 7
    if check_representation(representation) == "task":
        var += [pos ** 2] * 3 + [ang ** 2] * 3
    return np.array(var)


def calibration_fractions(trajectories: Sequence[np.ndarray], observe_distance: float, n: int = 3) -> list:
    """Per demonstration, the observed fractions of its held-out prefixes in the calibration.

    The paper mode predicts once, after ``observe_distance`` of wrist motion (fraction f of the
    demo); the continuous mode re-plans on every longer prefix, up to the end of the approach where
    the gripper closes. The calibration observes n fractions evenly spaced from f to
    :data:`LAST_PREFIX`: f + k (LAST_PREFIX - f) / (n - 1), k = 0..n-1 (only f if f is later).
    Without a late prefix the score sees only predictions of the whole remaining approach, whose
    timing errors a large wrist noise hedges, and none of the final approach, which a large wrist
    noise blurs (the grasp pose predicted 1-2 cm off on some folds).

    Parameters
    ----------
    trajectories : sequence of ndarray (T_i, D), wrist xyz in columns 0-2
    observe_distance : float, m
    n : int >= 2, fractions per demo

    Returns
    -------
    list of K tuples of floats in (0, 1)
    """
    if int(n) < 2:
        raise InvalidInputError(f"n must be an int >= 2 (the decision point and the last prefix), got {n!r}")
    out = []
    for x in trajectories:
        T = x.shape[0]
        m = window_length(x[:, :3], observe_distance)
        f = min(m if m is not None else T // 2, T - 1) / T
        f = max(f, 1.0 / T)
        if f >= LAST_PREFIX:
            out.append((f,))
        else:
            out.append(tuple(f + k * (LAST_PREFIX - f) / (n - 1) for k in range(n)))
    return out


def task_trajectory(x: np.ndarray, pose: Callable, R_ref: np.ndarray) -> np.ndarray:
    """A trajectory (T, 10) of wrist and joints extended by the grasp-site pose of its joints: (T, 16).

    Parameters
    ----------
    x : ndarray, shape (T, 10)
    pose : callable
        ``pose(q (7,)) -> (position (3,), orientation (3, 3))`` of the grasp site (forward kinematics).
    R_ref : ndarray, shape (3, 3)
        Reference orientation of the rotation-vector DoFs.

    The rotation vectors must stay continuous along the trajectory: a jump of more than pi between
    rows (a grasp a half turn from the reference) raises :class:`InvalidInputError`.
    """
    x = np.asarray(x, dtype=float)
    out = np.empty((x.shape[0], 16))
    out[:, :10] = x
    for i, q in enumerate(x[:, 3:10]):
        p, R = pose(q)
        out[i, 10:13] = p
        out[i, 13:16] = so3_log(R @ R_ref.T)
    jumps = np.linalg.norm(np.diff(out[:, 13:16], axis=0), axis=1)
    if jumps.size and jumps.max() > math.pi:
        raise InvalidInputError(f"the grasp orientation's rotation vector jumps by {jumps.max():.2f} rad "
                                "between rows (a half turn from the reference), expected a continuous path")
    return out


@dataclass(frozen=True)
class InteractionModel:
    """An interaction ProMP plus what a policy needs to use it.

    Attributes
    ----------
    promp : ProMP
        Fitted over (wrist xyz, robot DoFs); its fitted state is as learned.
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
        the rotations), which the corrections hold; None: position only. In the task
        representation it is ``R_ref``, the reference of the rotation-vector DoFs (always set).
    cup_box : ndarray, shape (3, 2), optional
        Where the demonstrations handed the cup over (per axis low, high; world, m), widened by
        ``box_margin``: the corrections reach only for a cup estimated inside it.
    representation : str
        What the robot DoFs are (one of :data:`REPRESENTATIONS`).
    phase_prior_scale : float
        Factor on the learned phase prior's std with which phase samples are drawn (see
        :attr:`sampler`); the fitted ``promp.Sigma_alpha_`` stays as learned.
    """

    promp: ProMP
    dt: float
    cup_offset: np.ndarray
    evidence_threshold: float
    train_evidence: np.ndarray
    observe_distance: float
    grasp_rotation: np.ndarray | None = None
    cup_box: np.ndarray | None = None
    representation: str = "joint"
    phase_prior_scale: float = 1.0

    def __post_init__(self):
        check_representation(self.representation)
        if self.representation == "task" and self.grasp_rotation is None:
            raise InvalidInputError("the task representation needs grasp_rotation (R_ref), got None")
        object.__setattr__(self, "_sampler", _scaled_prior(self.promp, self.phase_prior_scale))

    @property
    def sampler(self) -> ProMP:
        """The ProMP the policies predict with: ``promp`` itself for ``phase_prior_scale`` 1, else a
        copy whose phase prior's std is widened by that factor (the learned model is unchanged)."""
        return self._sampler

    @property
    def robot_dims(self) -> tuple[int, ...]:
        """The robot DoFs the policies predict (:func:`robot_dims` of the representation)."""
        return robot_dims(self.representation)

    def pose_of(self, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Task representation: (grasp position (3,) m, orientation (3, 3)) of a prediction row (16,)."""
        if self.representation != "task":
            raise InvalidInputError(f"pose_of needs the task representation, the model is {self.representation!r}")
        return row[10:13], so3_exp(row[13:16]) @ self.grasp_rotation

    @property
    def mean_alpha(self) -> float:
        """Mean training phase parameter alpha (1/s)."""
        return float(np.mean(self.promp.alphas_[:, 0]))


def _scaled_prior(promp: ProMP, scale: float) -> ProMP:
    scale = float(scale)
    if not np.isfinite(scale) or scale <= 0:
        raise InvalidInputError(f"phase_prior_scale must be a finite float > 0, got {scale!r}")
    if scale == 1.0:
        return promp
    wide = copy.copy(promp)  # shares the learned arrays; only the phase prior is replaced
    wide.Sigma_alpha_ = promp.Sigma_alpha_ * scale ** 2
    return wide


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
    cov_prior: float | None = None,
    noise_std: tuple[float, float] | None = None,
    wrist_noise_floor: float = 0.0,
    max_iter: int = 100,
    phase_prior_scale: float = 1.0,
    refine: int = 4,
    grasp_rotations: np.ndarray | None = None,
    box_margin: float = 0.1,
    representation: str = "joint",
    kinematics=None,
    calibrate_refit: str = CALIBRATION_REFIT,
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
        new movements of the same kind while a movement of another kind (a person walking
        sideways) falls below it (tests/test_policy.py checks both).
    n_samples : int
        Phase samples per round (of ``refine`` + 1) in the calibration (as the paper mode).
    rng : int or Generator
        Seed for the phase samples of the calibration.
    cov_prior : float or None
        Strength (pseudo-demos) of the isotropic prior on Sigma_w (see :class:`ProMP`); None (the
        default): calibrated (``ProMP.prior_strength_``). :data:`HAND_SET_COV_PRIOR` is the value
        set by hand before the calibration: with about 20 demos and 200 weights a strong isotropic
        prior lets the observed wrist be explained by components uncorrelated with the robot,
        which blurs the robot's prediction.
    noise_std : (float, float) or None
        Fixed observation noise std of the wrist (m) and of the joints (rad), per DoF as
        :func:`observation_noise_var` says (the task representation's pose DoFs reuse them), used
        by the EM and by inference; None (the default): the EM learns its residual noise and the
        noise of inference is calibrated (``ProMP.predict_noise_var_``).
        :data:`HAND_SET_NOISE_STD` is the value set by hand before the calibration. Both
        ``noise_std`` and ``cov_prior`` given: no calibration.
    wrist_noise_floor : float
        Std (m) below which the calibrated wrist noise is not taken: the sensor's known noise
        (default 0). Not used when ``noise_std`` is given.
    max_iter : int
        EM iterations at most.
    phase_prior_scale : float
        The phase prior's standard deviation is multiplied by this before phase samples are drawn
        from it (1 = the paper); held in :attr:`InteractionModel.sampler`, the learned
        ``Sigma_alpha_`` is not changed. The samples carry no prior weight (eq. 19, footnote 4),
        so a wider prior only spreads the samples.
    refine : int
        Rounds of importance resampling of the phase in the calibration (see ``ProMP.predict``);
        use the policies' value, so that the threshold and the test evidence are estimated alike.
    grasp_rotations : ndarray, shape (K, 3, 3), optional
        Per demonstration, the grasp site's orientation at the handover (forward kinematics of the
        last taught joints); their mean rotation becomes ``InteractionModel.grasp_rotation``.
    calibrate_refit : {"calibrated", "search"}
        The noise under which the calibration refits the weights (``ProMP.fit(calibrate_refit=)``):
        default :data:`CALIBRATION_REFIT`, the calibrated noise itself; "search" is the core's
        default. Not used when the observation model is not calibrated.
    box_margin : float
        Margin (m) around the demonstrations' handover places of ``InteractionModel.cup_box``.
    representation : str
        One of :data:`REPRESENTATIONS` (see the module docstring).
    kinematics : object, optional
        Task representation: the grasp site's forward kinematics, an object with
        ``pose(q (7,)) -> (position (3,), orientation (3, 3))``; default
        :class:`handover_sim.sim.ik.ArmKinematics` of the handover scene.
    **promp_kwargs
        Passed to :class:`ProMP`.
    """
    representation = check_representation(representation)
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
    rng = check_random_state(rng)
    if representation == "task":
        if kinematics is None:
            from handover_sim.sim.ik import ArmKinematics
            from handover_sim.sim.scene import HandoverScene

            kinematics = ArmKinematics(HandoverScene())
        if grasp_rotation is None:  # the mean of the taught grasps' orientations
            U, _, Vt = np.linalg.svd(np.mean([kinematics.pose(x[-1, 3:10])[1] for x in trajectories], axis=0))
            grasp_rotation = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
        trajectories = [task_trajectory(x, kinematics.pose, grasp_rotation) for x in trajectories]
    noise_var = observation_noise_var(representation, noise_std)
    promp = ProMP(trajectories[0].shape[1], n_basis=n_basis, cov_prior=cov_prior, noise_var=noise_var,
                  **promp_kwargs)
    promp.fit(trajectories, dt, method=method, max_iter=max_iter, calibrate_dims=list(WRIST_DIMS),
              calibrate_target_dims=list(robot_dims(representation)),
              calibrate_fractions=calibration_fractions(trajectories, observe_distance),
              calibrate_refine=refine, calibrate_search=CALIBRATION_SEARCH, calibrate_max_folds=CALIBRATION_FOLDS,
              calibrate_criterion=CALIBRATION_CRITERION, calibrate_grid=CALIBRATION_GRID,
              calibrate_refit=calibrate_refit)
    if noise_var is None and promp.calibration_ is not None:
        w = list(WRIST_DIMS)
        promp.predict_noise_var_[w] = np.maximum(promp.predict_noise_var_[w], float(wrist_noise_floor) ** 2)
    sampler = _scaled_prior(promp, phase_prior_scale)
    ev = []
    for x in trajectories:
        m = window_length(x[:, :3], observe_distance) or x.shape[0]
        pred = sampler.predict(x[:m, :3], dt, dims=list(WRIST_DIMS), n_samples=n_samples, rng=rng,
                               refine=refine, return_var=False, out_dims=[0], steps=[0])  # evidence only
        ev.append(pred.log_evidence / (3 * m))
    ev = np.asarray(ev)
    return InteractionModel(
        promp=promp, dt=float(dt), cup_offset=cup_offsets.mean(axis=0),
        evidence_threshold=float(ev.min() - evidence_margin), train_evidence=ev,
        observe_distance=float(observe_distance), grasp_rotation=grasp_rotation,
        cup_box=np.column_stack([places.min(axis=0) - box_margin, places.max(axis=0) + box_margin]),
        representation=representation, phase_prior_scale=float(phase_prior_scale),
    )
