"""The configuration of the handover leave-one-out evaluation (written into every results file)."""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.policy.model import CALIBRATION_REFIT, HAND_SET_COV_PRIOR, check_representation
from handover_sim.policy.phase import Continuous, PlanOnce
from handover_sim.policy.policy import POLICY_NAMES
from handover_sim.policy.tracking import Tracking

__all__ = ["SCHEMA", "STRESS_CONDITIONS", "LoocvConfig", "sensor_noise", "fold_group"]

SCHEMA = "handover_sim.loocv/1"
OBSERVATION_MODELS = ("calibrated", "hand-set")
CALIBRATION_REFITS = ("calibrated", "search")  # ProMP.fit(calibrate_refit=) of a calibrated fold
STRESS_CONDITIONS = ("nominal", "noise_1cm", "occlusion_30pct", "duration_outside_30pct", "pause",
                     "speed_change")


@dataclass(frozen=True)
class LoocvConfig:
    """Settings of the leave-one-out evaluation (written into every results file).

    Attributes
    ----------
    methods : tuple of str
        Policies to evaluate (names from ``handover_sim.policy.POLICY_NAMES``).
    seed : int
        Seed of observation noise and phase sampling; fold i, method j use seeds derived from it
        (:mod:`handover_sim.experiments.handover.folds`).
    n_basis : int
        Basis functions per DoF of the interaction ProMP.
    method : str
        ProMP learning method ("em" or "lstsq").
    em_iters : int
        EM iterations (a few keep a fold's fit at a few seconds; the held-out predictions change
        little after them).
    observe_distance : float
        Wrist displacement (m) after which the paper-mode, time-aligned and fixed-phase policies
        decide; also where the decision metrics are taken (the paper's 50 cm).
    paper_samples, continuous_samples : int
        Phase samples of the paper mode (15, as in the paper) and of the continuous mode (the
        continuous estimator's default).
    tracker_particles : int
        Particles of the "online-tracker" policy's phase tracker.
    obs_noise_std : float
        Motion-capture noise of the wrist observation, m (the "noise_1cm" condition uses 0.01).
    model_wrist_noise : float
        With ``observation_model="hand-set"``: the wrist observation noise std the interaction
        ProMP assumes, m; the model uses ``max(model_wrist_noise, sensor noise)``: the robot knows
        its sensor's noise, so under 1 cm noise its model (and the evidence threshold calibrated
        with it) assumes 1 cm. Calibrated: the sensor noise is the floor of the calibrated value.
    model_cov_prior : float
        With ``observation_model="hand-set"``: the strength (pseudo-demos) of the interaction
        ProMP's Sigma_w prior (default the hand-set 1e-3).
    observation_model : str
        "calibrated" (default: the interaction ProMP learns its noise and prior strength from the
        training demos, the sensor noise as the wrist noise's floor) or "hand-set" (wrist
        ``model_wrist_noise``, joints 3 mrad, ``model_cov_prior``: by default the values chosen by
        hand before the calibration).
    calibrate_refit : str
        With ``observation_model="calibrated"``: the noise under which the calibration refits the
        weights, "calibrated" (the default, the calibrated noise itself,
        ``handover_sim.policy.model.CALIBRATION_REFIT``) or "search" (the ProMP core's default, a
        multiple of it chosen on held-out prefixes; ``ProMP.fit(calibrate_refit=)``).
    phase_prior_scale : float
        Factor on the phase prior's std before sampling (see ``fit_interaction_model``).
    refine : int
        Rounds of importance resampling of the phase in the online policies and the evidence
        calibration (see :mod:`handover_sim.policy.phase`); 0 samples the prior only, as the paper
        does.
    condition : str
        One of :data:`STRESS_CONDITIONS` ("nominal" is the plain LOOCV).
    representation : str
        The interaction model's representation (``handover_sim.policy.REPRESENTATIONS``): "task"
        (the default, as every ``handover-sim`` command's: wrist -> joints and grasp-site pose,
        the pose followed by differential IK) or "joint" (the paper's: wrist -> 7 joint angles,
        commanded as predicted).
    terminal_correction : bool
        Run the policies' corrections (early alignment, terminal servo toward the observed cup,
        touch reflex, waiting for a cup out of reach); False runs the ProMP alone.
    n_folds : int or None
        None: leave-one-out (fold i holds out demo i). An int: K-fold cross-validation with that
        many folds of consecutive demos; every demo is still tested once, by the model learned
        without its fold (for large demo sets, where K models would cost too much).
    """

    methods: tuple[str, ...] = ("online-paper", "online-continuous", "time-aligned", "fixed-phase")
    seed: int = 0
    n_basis: int = 20
    method: str = "em"
    em_iters: int = 5
    observe_distance: float = 0.5
    paper_samples: int = PlanOnce.DEFAULT_N_SAMPLES
    continuous_samples: int = Continuous.DEFAULT_N_SAMPLES
    tracker_particles: int = Tracking.DEFAULT_N_PARTICLES
    obs_noise_std: float = 0.001
    model_wrist_noise: float = 0.003
    model_cov_prior: float = HAND_SET_COV_PRIOR
    observation_model: str = "calibrated"
    calibrate_refit: str = CALIBRATION_REFIT
    phase_prior_scale: float = 1.0
    refine: int = 4
    condition: str = "nominal"
    representation: str = "task"
    terminal_correction: bool = False
    n_folds: int | None = None

    def __post_init__(self):
        if self.condition not in STRESS_CONDITIONS:
            raise UnknownNameError("condition", self.condition, STRESS_CONDITIONS)
        for m in self.methods:
            if m not in POLICY_NAMES:
                raise UnknownNameError("policy", m, POLICY_NAMES)
        check_representation(self.representation)  # a wrong name fails here, not in a worker
        if isinstance(self.seed, bool) or not isinstance(self.seed, numbers.Integral) or self.seed < 0:
            raise InvalidInputError(f"seed must be an int >= 0, got {self.seed!r}")
        if self.observation_model not in OBSERVATION_MODELS:
            raise UnknownNameError("observation model", self.observation_model, OBSERVATION_MODELS)
        if self.calibrate_refit not in CALIBRATION_REFITS:
            raise UnknownNameError("calibration refit", self.calibrate_refit, CALIBRATION_REFITS)
        for name in ("model_wrist_noise", "model_cov_prior"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise InvalidInputError(f"{name} must be a finite number >= 0, got {v!r}")
        if self.n_folds is not None and (not isinstance(self.n_folds, int) or self.n_folds < 2):
            raise InvalidInputError(f"n_folds must be None (leave-one-out) or an int >= 2, got {self.n_folds!r}")

    @classmethod
    def from_dict(cls, d: dict) -> "LoocvConfig":
        """The config written in a results file (lists back to tuples)."""
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})


def sensor_noise(config: LoocvConfig) -> float:
    """Std of the wrist observation noise under ``config.condition``, m."""
    return 0.01 if config.condition == "noise_1cm" else config.obs_noise_std


def fold_group(config: LoocvConfig, n_demos: int, i: int) -> int:
    """The cross-validation fold of demo ``i`` of ``n_demos``: ``i`` itself for leave-one-out, else
    the index of its block of consecutive demos (``config.n_folds`` blocks)."""
    if config.n_folds is None:
        return int(i)
    k = min(config.n_folds, n_demos)
    return int(i * k // n_demos)
