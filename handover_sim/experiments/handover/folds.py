"""One fold of the handover leave-one-out evaluation: set up, run every method, keep artifacts.

For fold i of the K demonstrations, an interaction ProMP is learned by EM from the other K-1 (or, in
K-fold mode, ``config.n_folds``, from the demos outside demo i's block), the
human replays demonstration i's motion in physics (under ``config.condition``), and every policy of
``config.methods`` runs the handover in closed loop (``run_episode``): the robot really has to take
the cup from the human's hand. The taught joint trajectory of demo i is the ground truth of the
metrics (:mod:`~handover_sim.experiments.handover.metrics`).

Seeds: every random stream of a fold is derived from ``config.seed`` by
:func:`handover_sim._rng.derive_seed` with the fold index and a stream number below, so that folds
and methods are independent of each other and of the number of worker processes. A method's streams
are numbered by its place in :data:`handover_sim.policy.POLICY_NAMES` (:func:`method_stream`), not by
its place in ``config.methods``: a method draws the same phase samples and sensor noise whichever
other methods run beside it, in whatever order.
"""

from __future__ import annotations

import importlib
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from handover_sim._rng import derive_seed
from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments.handover.config import LoocvConfig, fold_group, sensor_noise
from handover_sim.experiments.handover.metrics import episode_record
from handover_sim.policy.model import WRIST_DIMS
from handover_sim.policy.policy import POLICY_NAMES

__all__ = [
    "STREAM_POLICY", "STREAM_EPISODE", "STREAM_RECORDING", "STREAM_MODEL", "fold_seed", "method_stream", "episode_seed",
    "EpisodeArtifact", "FoldArtifacts", "FoldResult", "run_fold", "fold_setup", "fold_policy", "fit_key",
    "test_motion", "recorded_trajectories",
]

#: stream numbers of :func:`fold_seed`: method j's policy uses ``STREAM_POLICY + j``, its episode
#: (observation noise) ``STREAM_EPISODE + j``, j = :func:`method_stream` of its name; the training
#: demos' recording noise and the model's evidence calibration one stream each
STREAM_POLICY = 0
STREAM_EPISODE = 50
STREAM_RECORDING = 98
STREAM_MODEL = 99


def fold_seed(seed: int, fold: int, stream: int) -> int:
    """The seed of stream ``stream`` of fold ``fold`` under the experiment seed ``seed``."""
    return derive_seed(seed, fold, stream)


def method_stream(name: str) -> int:
    """The offset j of method ``name``'s policy and episode streams: its index in
    :data:`handover_sim.policy.POLICY_NAMES`, so that its draws do not depend on which other methods
    run beside it or in what order."""
    if name not in POLICY_NAMES:
        raise UnknownNameError("policy", name, POLICY_NAMES)
    return POLICY_NAMES.index(name)


def episode_seed(config: LoocvConfig, fold: int, name: str) -> int:
    """The seed of method ``name``'s episode (sensor noise) on fold ``fold``, as the LOOCV runs it."""
    return fold_seed(config.seed, fold, STREAM_EPISODE + method_stream(name))


@dataclass
class EpisodeArtifact:
    """What one method's episode left for the figures: its result, decision and phase history."""

    result: Any  # EpisodeResult
    decision: dict | None
    history: list


@dataclass
class FoldArtifacts:
    """A fold's data for figures and videos, so that they need not run the fold again."""

    fold: int
    test_demo: Any  # Demonstration
    train_trajectories: list
    model: Any  # InteractionModel
    motion: Any  # HumanMotion of the test fold
    episodes: dict = field(default_factory=dict)  # method name -> EpisodeArtifact


@dataclass
class FoldResult:
    """One fold's records (JSON-ready dicts, one per method), median policy ms per method, the
    observation model its interaction model inferred with (:func:`model_record`), and the
    artifacts if asked for."""

    fold: int
    records: list
    timing: dict
    artifacts: FoldArtifacts | None = None
    model: dict | None = None


def model_record(model, fold: int) -> dict[str, Any]:
    """The observation model of a fold's interaction model, JSON-ready: the wrist noise inference
    assumes (mm, the sensor's floor applied), the prior strength kappa of its weight prior, and
    for a calibrated model where its search ended at the edge of a range (``edge``, the messages
    its CalibrationWarning carries; a worker process prints each warning once, so the file is
    where every fold's is kept) and which DoFs' refit noise was raised for a wide prior."""
    p = model.promp
    cal = p.calibration_
    kappa = p.prior_strength_ if p.prior_strength_ is not None else p.cov_prior_
    return {"fold": int(fold), "calibrated": cal is not None,
            "wrist_noise_mm": [float(1000.0 * np.sqrt(p.predict_noise_var_[d])) for d in WRIST_DIMS],
            "prior_strength": float(kappa),
            "calibration_edge": list(cal.get("edge", [])) if cal is not None else [],
            "spread_raised": [int(r[0]) for r in cal.get("spread_raised") or []] if cal is not None else []}


def run_fold(demos, fold: int, config: LoocvConfig, *, keep_artifacts: bool = False,
             model_cache: dict | None = None) -> FoldResult:
    """Train on all demos but ``fold``, run every method of ``config`` on the held-out one.

    Runs with one BLAS thread (threadpoolctl, restored afterwards): the ProMP core works on many
    small matrices, for which OpenBLAS's threads cost more than they give, and folds run in
    parallel processes.

    Parameters
    ----------
    demos : DemoSet or sequence of Demonstration
    fold : int
        Index of the held-out demonstration.
    config : LoocvConfig
    keep_artifacts : bool
        Also return :class:`FoldArtifacts` (predictions and logs for figures).
    model_cache : dict, optional
        Reuse the interaction model fitted on the same training set under the same :func:`fit_key`
        (the conditions of a fold share one, and in K-fold mode the demos of a block; the fit is
        deterministic, so reuse changes no result). One cache serves one demo set.
    """
    from threadpoolctl import threadpool_limits

    importlib.import_module("scipy.linalg")  # loads scipy's own OpenBLAS before the limit is set

    # threadpoolctl limits only the BLAS libraries loaded when the block is entered: scipy brings a
    # second OpenBLAS, which (imported inside the block) would run multi-threaded, and the fold's
    # results would then depend on whether scipy had been imported before (a fresh worker process
    # or not) - in the last bits, which the closed loop amplifies to whole outcomes
    with threadpool_limits(limits=1):
        return _run_fold(demos, fold, config, keep_artifacts=keep_artifacts, model_cache=model_cache)


def _run_fold(demos, fold: int, config: LoocvConfig, *, keep_artifacts: bool, model_cache) -> FoldResult:
    from handover_sim.sim.episode import TaskConfig, run_episode
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    scene = HandoverScene()
    kin = ArmKinematics(scene)
    train, test, model, motion, occlusion = fold_setup(demos, fold, config, scene=scene, kinematics=kin,
                                                       model_cache=model_cache)
    ep_cfg = TaskConfig(obs_noise_std=sensor_noise(config), occlusion=occlusion)
    records, timing = [], {}
    art = None
    if keep_artifacts:
        art = FoldArtifacts(fold=fold, test_demo=test, train_trajectories=recorded_trajectories(
                                train, config, fold_group(config, len(demos), fold)),
                            model=model, motion=motion)
    for name in config.methods:
        policy = fold_policy(name, model, motion, config, fold, joint_range=scene.joint_range, kinematics=kin)
        res = run_episode(scene, motion, policy, config=ep_cfg,
                          rng=episode_seed(config, fold, name))
        records.append(episode_record(res, policy, test, motion, fold=fold, method=name,
                                      condition=config.condition))
        timing[name] = float(np.median(res.policy_ms)) if res.policy_ms.size else None
        if art is not None:
            art.episodes[name] = EpisodeArtifact(result=res, decision=policy.decision, history=policy.history_)
    return FoldResult(fold=fold, records=records, timing=timing, artifacts=art, model=model_record(model, fold))


def test_motion(demo, condition: str, durations: np.ndarray, fold: int):
    """The human motion of the test fold under a stress condition, and its occlusion window (s)
    or None."""
    from handover_sim.sim.human import HumanMotion

    d = dict(demo.motion)
    occlusion = None
    if condition == "duration_outside_30pct":
        lo, hi = float(durations.min()), float(durations.max())
        d["duration"] = 0.7 * lo if fold % 2 == 0 else 1.3 * hi
    elif condition == "pause":
        d["pause_at"], d["pause_s"] = 0.5, 1.0
    elif condition == "speed_change":
        # the two-phase profiles: the phase rate runs from 1.5 to 0.5 of the mean (fast-slow) or
        # back; the second half of the time is 1.67x slower (faster) than the first on average
        d["profile"] = "fast-slow" if fold % 2 == 0 else "slow-fast"
    motion = HumanMotion(**d)
    if condition == "occlusion_30pct":
        # 30% of the observation window (start to 50 cm of wrist motion) occluded, in its middle
        t = motion.times(0.01)
        w = motion.wrist(t)
        t50 = t[np.argmax(np.linalg.norm(w - w[0], axis=1) >= 0.5)]
        occlusion = (0.35 * t50, 0.65 * t50)
    return motion, occlusion


test_motion.__test__ = False  # not a pytest test


def fold_setup(demos, fold: int, config: LoocvConfig, *, scene=None, kinematics=None,
               model_cache: dict | None = None):
    """Fold ``fold``: (train demos, test demo, interaction model learned on train, test motion under
    ``config.condition``, its occlusion window or None).

    ``scene``: a HandoverScene to reuse for the forward kinematics of the demos' grasps (its state
    is left alone); default a new one. ``kinematics``: the arm's (``ArmKinematics``), for the task
    representation; default one of ``scene``. The training set is every demo outside test demo
    ``fold``'s cross-validation fold (:func:`fold_group`); the model's seeds are the fold's.
    """
    from handover_sim.policy import fit_interaction_model
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    if not 0 <= fold < len(demos):
        raise InvalidInputError(f"fold must be in [0, {len(demos)}), got {fold}")
    g = fold_group(config, len(demos), fold)
    train = [d for i, d in enumerate(demos) if fold_group(config, len(demos), i) != g]
    test = demos[fold]
    key = (len(demos), g, fit_key(config))
    if model_cache is not None and key in model_cache:
        model = model_cache[key]
    else:
        scene = HandoverScene() if scene is None else scene  # forward kinematics of the demos' grasps
        if config.representation == "task" and kinematics is None:
            kinematics = ArmKinematics(scene)
        model = fit_interaction_model(
            recorded_trajectories(train, config, g), test.dt,
            cup_offsets=np.array([d.cup_place - d.place for d in train]),
            n_basis=config.n_basis, method=config.method, max_iter=config.em_iters,
            observe_distance=config.observe_distance, rng=fold_seed(config.seed, g, STREAM_MODEL),
            **_observation_model(config),
            phase_prior_scale=config.phase_prior_scale, refine=config.refine,
            grasp_rotations=np.array([scene.site_pose_at(d.q[-1])[1] for d in train]),
            representation=config.representation, kinematics=kinematics,
        )
        if model_cache is not None:  # the models of one training set at a time (one per fit_key)
            for k in [k for k in model_cache if k[:2] != key[:2]]:
                del model_cache[k]
            model_cache[key] = model
    motion, occlusion = test_motion(test, config.condition, np.array([d.duration for d in demos]), fold)
    return train, test, model, motion, occlusion


#: the LoocvConfig fields that do not enter a fold's interaction model (the condition does, through
#: its sensor noise alone); every other field, present or added later, is part of :func:`fit_key`
NOT_IN_FIT = ("methods", "paper_samples", "continuous_samples", "tracker_particles", "terminal_correction",
              "condition")


def fit_key(config: LoocvConfig) -> tuple:
    """What a fold's interaction model depends on in ``config``: two configs with the same key fit
    the same model on the same training demos (so the conditions of a fold can share one)."""
    fields = {k: v for k, v in asdict(config).items() if k not in NOT_IN_FIT}
    return tuple(sorted(fields.items())) + (("sensor_noise", sensor_noise(config)),)


def _observation_model(config: LoocvConfig) -> dict:
    """The observation-model arguments of ``fit_interaction_model`` under ``config``."""
    from handover_sim.policy.model import HAND_SET_NOISE_STD

    if config.observation_model == "hand-set":
        return {"noise_std": (max(config.model_wrist_noise, sensor_noise(config)), HAND_SET_NOISE_STD[1]),
                "cov_prior": config.model_cov_prior}
    return {"noise_std": None, "cov_prior": None, "wrist_noise_floor": sensor_noise(config),
            "calibrate_refit": config.calibrate_refit}


def fold_policy(name: str, model, motion, config: LoocvConfig, fold: int, *, joint_range=None,
                kinematics=None):
    """The policy ``name`` of fold ``fold``, seeded as in the LOOCV (``joint_range``: the arm's,
    rad, (7, 2); default the scene MJCF's; ``kinematics``: the arm's, for the task
    representation's differential IK, default the scene's). The execution follows the model's
    representation; the corrections run if ``config.terminal_correction``."""
    from handover_sim.policy import make_policy

    j = method_stream(name)
    n_samples = {"online-continuous": config.continuous_samples,
                 "online-tracker": config.tracker_particles}.get(name, config.paper_samples)
    return make_policy(name, model, alpha_true=1.0 / motion.t_end,
                       rng=fold_seed(config.seed, fold, STREAM_POLICY + j),
                       observe_distance=config.observe_distance, n_samples=n_samples,
                       refine=config.refine, joint_range=joint_range,
                       terminal_correction=config.terminal_correction, kinematics=kinematics)


def recorded_trajectories(train, config: LoocvConfig, fold: int) -> list[np.ndarray]:
    """The training demos as the robot recorded them, each (T_i, 10): wrist with motion-capture
    noise, joints exact.

    The demonstrations store the noise-free wrist; a motion-capture system would have added about
    ``config.obs_noise_std`` of noise, seeded per cross-validation fold (``fold``: its index).
    """
    rng = np.random.default_rng(fold_seed(config.seed, fold, STREAM_RECORDING))
    out = []
    for d in train:
        x = d.trajectory()
        x[:, :3] += config.obs_noise_std * rng.standard_normal((x.shape[0], 3))
        out.append(x)
    return out
