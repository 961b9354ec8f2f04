"""Phase estimators: when and with which phase the interaction model predicts the robot's motion.

A phase estimator watches the observed wrist and now and then hands the policy a new plan (a
``Prediction`` of the interaction ProMP). All implement :class:`PhaseEstimator`:

:class:`PlanOnce`
    The paper's protocol: observe the wrist until it has moved ``observe_distance``, sample
    ``n_samples`` phases from p(alpha), predict once (eq. 19-26). By default the samples are
    refined by ``refine`` rounds of importance resampling around the phase posterior (an
    addition to the paper; ``refine=0`` is its plain prior sampling). A movement whose log
    evidence per observed coordinate is below the model's calibrated threshold fits no learned
    phase: the estimator declines.
:class:`Continuous`
    Predict again at every control step from the first ``start_distance`` of motion on (judged on
    ``start_window``-row means, so that sensor noise does not start it), with the incremental
    online predictor. The first plan refines its samples as :class:`PlanOnce` does, and every
    ``resample_every`` steps they are drawn anew around the current posterior.
:class:`TimeAligned`
    The comparison of the paper's Fig. 7(a) (Maeda et al. [2]): conditioning with the test
    movement's *true* phase, which in reality needs the whole movement first; an oracle upper
    bound, with the same observation window as :class:`PlanOnce`.
:class:`FixedPhase`
    Conditioning with the mean training phase: what ignoring speed costs.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple, Protocol, runtime_checkable

import numpy as np

from handover_sim.errors import HandoverSimError, InvalidInputError
from handover_sim.policy.model import WRIST_DIMS, InteractionModel
from handover_sim.policy.wrist import MotionStart, WristHistory

__all__ = [
    "PhaseUpdate",
    "PhaseEstimator",
    "PlanOnce",
    "TimeAligned",
    "FixedPhase",
    "Continuous",
    "evidence_per_coord",
    "GatedEstimator",
    "check_int",
]


class PhaseUpdate(NamedTuple):
    """What a phase estimator hands the policy at one control step.

    Attributes
    ----------
    prediction : Prediction or None
        A new plan to follow from this step on, or None (keep the current one).
    final : bool
        No more plans will come: the policy keeps its plan with all rows (:meth:`complete`).
    wrist_path : ndarray, shape (T, 3), or None
        A refreshed predicted wrist path (m) for the corrections, or None. A ``prediction`` whose
        wrist rows are finite replaces it.
    hold : bool
        The person stands still: the policy repeats its last command at this step.
    """

    prediction: Any = None
    final: bool = False
    wrist_path: np.ndarray | None = None
    hold: bool = False


_NOTHING = PhaseUpdate()


@runtime_checkable
class PhaseEstimator(Protocol):
    """The interface of a phase estimator (the policy's planning part)."""

    name: str

    def reset(self, model: InteractionModel, *, dt: float, rng: np.random.Generator,
              wrist_path: bool = False) -> None:
        """Start an episode; ``wrist_path``: refresh the predicted wrist path in updates."""

    def update(self, obs, wrist: WristHistory) -> PhaseUpdate:
        """Take in the step's observation (``wrist`` already holds its row)."""

    def complete(self, plan):
        """``plan`` with all its rows (an estimator may compute only the rows a step uses)."""

    @property
    def declined(self) -> bool:
        """The movement fits no learned phase; no plan will come."""

    @property
    def decision(self) -> dict | None:
        """The prediction at ``observe_distance`` of wrist motion, with its time, step, posterior
        mean alpha (1/s) and log evidence per observed coordinate, or None before it."""


def evidence_per_coord(prediction, wrist: WristHistory) -> float:
    """Log evidence of ``prediction`` per observed (finite) wrist coordinate: occluded rows do not
    count."""
    n = wrist.n_finite if prediction.n_observed == len(wrist) else int(
        np.isfinite(wrist.array()[: prediction.n_observed]).sum())
    return float(prediction.log_evidence / max(1, n))


def check_int(name: str, value, low: int) -> int:
    """``value`` as an int if it is an integer >= ``low`` (bools refused), else InvalidInputError."""
    if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or value < low:
        raise InvalidInputError(f"{name} must be an int >= {low}, got {value!r}")
    return int(value)


class GatedEstimator:
    """Evidence gating and the decision record, shared by the estimators below and by
    ``policy.tracking.Tracking``."""

    name = "phase"

    def __init__(self, *, observe_distance: float, n_samples: int, refine: int, refine_floor: float):
        self.observe_distance = float(observe_distance)
        self.n_samples = check_int("n_samples", n_samples, 1)
        self.refine = check_int("refine (rounds)", refine, 0)
        self.refine_floor = float(refine_floor)

    def reset(self, model: InteractionModel, *, dt: float, rng: np.random.Generator,
              wrist_path: bool = False) -> None:
        self.model_ = model
        self.dt_ = float(dt)
        self.rng_ = rng
        self.want_wrist_path_ = bool(wrist_path)
        self.declined_ = False
        self.decision_: dict | None = None
        self.planned_ = False

    @property
    def declined(self) -> bool:
        return getattr(self, "declined_", False)

    @property
    def decision(self) -> dict | None:
        return getattr(self, "decision_", None)

    def complete(self, plan):
        return plan

    def _record_decision(self, obs, pred, wrist: WristHistory) -> None:
        if self.decision_ is None:
            self.decision_ = {
                "t": obs.t,
                "step": obs.step,
                "alpha_mean": float(pred.alpha_mean[0]),
                "log_evidence_per_coord": evidence_per_coord(pred, wrist),
                "prediction": pred,
            }

    def _check_evidence(self, pred, wrist: WristHistory) -> bool:
        if evidence_per_coord(pred, wrist) < self.model_.evidence_threshold:
            self.declined_ = True
        return not self.declined_


class PlanOnce(GatedEstimator):
    """Observe ``observe_distance`` of wrist motion, then predict once (the paper's protocol).

    Parameters
    ----------
    observe_distance : float
        Wrist displacement (m) from its first observed position at which the plan is made.
    n_samples : int
        Phase samples alpha_j per round (15 in the paper).
    refine : int
        Rounds of importance resampling of the phase around the last round's posterior
        (``ProMP.predict(refine=...)``); 0 samples the prior only, as the paper does.
    refine_floor : float
        Floor of the first resampling round's proposal spread, as a fraction of the prior's std
        (halved each round).
    """

    name = "online-paper"
    #: the default ``n_samples`` (the paper's 15)
    DEFAULT_N_SAMPLES = 15

    def __init__(self, *, observe_distance: float = 0.5, n_samples: int = DEFAULT_N_SAMPLES, refine: int = 4,
                 refine_floor: float = 0.3):
        super().__init__(observe_distance=observe_distance, n_samples=n_samples, refine=refine,
                         refine_floor=refine_floor)

    def _alpha(self):
        """The phase to condition with (1/s), or None to estimate it from the wrist."""
        return None

    def update(self, obs, wrist: WristHistory) -> PhaseUpdate:
        if self.planned_ or wrist.displacement_reached(self.observe_distance) is None:
            return _NOTHING
        pred = self.model_.sampler.predict(
            wrist.array(), self.dt_, dims=list(WRIST_DIMS), n_samples=self.n_samples,
            rng=self.rng_, alpha=self._alpha(), refine=self.refine, refine_floor=self.refine_floor,
        )
        self._record_decision(obs, pred, wrist)
        if self._alpha() is None and not self._check_evidence(pred, wrist):
            return _NOTHING
        self.planned_ = True
        return PhaseUpdate(pred)


class TimeAligned(PlanOnce):
    """Oracle: conditions with the test movement's true phase ``alpha_true`` (1/s).

    The time-aligned conditioning of Maeda et al. [2] needs the whole movement to align it; here
    the true phase is handed over, an upper bound of what alignment can give. Other parameters as
    :class:`PlanOnce`.
    """

    name = "time-aligned"

    def __init__(self, *, alpha_true: float, **kwargs):
        super().__init__(**kwargs)
        self.alpha_true = float(alpha_true)
        if not math.isfinite(self.alpha_true) or self.alpha_true <= 0:
            raise InvalidInputError(f"alpha_true must be a finite rate > 0 (1/s), got {alpha_true!r}")

    def _alpha(self):
        return self.alpha_true


class FixedPhase(PlanOnce):
    """Conditions with the model's mean training phase, ignoring the speed of the test movement."""

    name = "fixed-phase"

    def _alpha(self):
        return self.model_.mean_alpha


class Continuous(GatedEstimator):
    """Re-plan at every control step with the online predictor (an addition to the paper).

    Parameters
    ----------
    observe_distance : float
        Wrist displacement (m) at which the decision (the prediction the metrics judge) is
        recorded, as :class:`PlanOnce` plans.
    n_samples : int
        Phase samples of the online predictor.
    refine, refine_floor : int, float
        As :class:`PlanOnce`, for the first plan; later resampling rounds halve the floor each
        time down to ``min_resample_floor``.
    start_distance : float
        Displacement (m) of the mean of the last ``start_window`` observed rows from the mean of
        the first ones after which the robot starts to move.
    start_window : int
        Rows averaged for the start rule: on single rows, 1 cm sensor noise alone reaches 3 cm
        within a few steps, and the first plan (and its evidence check) would rest on a handful of
        noisy rows.
    resample_every : int
        Control steps between resampling rounds after the start.
    min_resample_floor : float
        Lowest proposal spread floor of the resampling, as a fraction of the prior's std.
    """

    name = "online-continuous"
    #: the default ``n_samples``
    DEFAULT_N_SAMPLES = 20

    def __init__(self, *, observe_distance: float = 0.5, n_samples: int = DEFAULT_N_SAMPLES, refine: int = 4,
                 refine_floor: float = 0.3, start_distance: float = 0.03, start_window: int = 10,
                 resample_every: int = 10, min_resample_floor: float = 0.03):
        super().__init__(observe_distance=observe_distance, n_samples=n_samples, refine=refine,
                         refine_floor=refine_floor)
        self.start_distance = float(start_distance)
        self.start_window = check_int("start_window (rows)", start_window, 1)
        self.resample_every = check_int("resample_every (steps)", resample_every, 1)
        self.min_resample_floor = float(min_resample_floor)

    def reset(self, model: InteractionModel, *, dt: float, rng: np.random.Generator,
              wrist_path: bool = False) -> None:
        super().reset(model, dt=dt, rng=rng, wrist_path=wrist_path)
        self.frozen_ = False
        self.n_resamples_ = 0
        self._resampled_at = 0
        self._start = MotionStart(distance=self.start_distance, window=self.start_window)
        self._wrist_path = None
        self.online_ = model.sampler.online(dims=list(WRIST_DIMS), n_samples=self.n_samples, rng=rng)

    @property
    def phase_samples(self) -> np.ndarray:
        """The online predictor's current phase samples, shape (S, P)."""
        return self.online_.phase_samples

    @property
    def frozen(self) -> bool:
        """No more re-plans (the movement is over)."""
        return self.frozen_

    @property
    def n_resamples(self) -> int:
        """Resampling rounds so far in this episode."""
        return self.n_resamples_

    def _resample(self, wrist: WristHistory) -> None:
        """Draw the phase samples anew around the current posterior (importance resampling) and
        take the rows seen so far in at once."""
        promp = self.model_.sampler
        floor = max(self.refine_floor / 2 ** self.n_resamples_, self.min_resample_floor)
        prop = promp.proposal_from(self.online_, min_std=floor)
        self.online_ = promp.online(dims=list(WRIST_DIMS), n_samples=self.n_samples, rng=self.rng_,
                                    proposal=prop, observed=wrist.array())
        self.n_resamples_ += 1
        self._resampled_at = self.online_.n_observed
        if self.want_wrist_path_:
            # the re-plans predict the robot DoFs only; refresh the predicted wrist path here
            self._wrist_path = self.online_.predict(out_dims=list(WRIST_DIMS),
                                                    return_var=False).mean[:, :3].copy()

    def update(self, obs, wrist: WristHistory) -> PhaseUpdate:
        if self.frozen_:
            return _NOTHING
        self._wrist_path = None
        try:
            self.online_.update(np.asarray(obs.wrist, dtype=float))
        except HandoverSimError:
            # the observation outlasts every sampled duration: the movement is over, keep the plan
            self.frozen_ = True
            return PhaseUpdate(final=True)
        if not self.planned_ and not self._start.reached(wrist):
            return _NOTHING
        if not self.planned_:
            # the first plan (and its evidence check, calibrated on refined samples) uses refined
            # samples too: ``refine`` rounds on the rows so far, as PlanOnce does
            for _ in range(self.refine):
                self._resample(wrist)
            self._resampled_at = self.online_.n_observed
        elif self.refine and self.online_.n_observed - self._resampled_at >= self.resample_every:
            self._resample(wrist)
        at_decision = self.decision_ is None and wrist.displacement_reached(self.observe_distance) is not None
        if at_decision or not self.planned_:
            pred = self.online_.predict(out_dims=None if at_decision else list(self.model_.robot_dims),
                                        return_var=True)
        else:
            # a re-plan is used for one step (rows k and k + 1) before the next replaces it: only
            # those rows are computed (the other rows of pred.mean are NaN; see complete)
            k = obs.step
            pred = self.online_.predict(out_dims=list(self.model_.robot_dims), return_var=False, horizon=k + 2,
                                        steps=[k, k + 1])
        if not self.planned_ and not self._check_evidence(pred, wrist):
            return PhaseUpdate(wrist_path=self._wrist_path)
        if at_decision:
            self._record_decision(obs, pred, wrist)
        self.planned_ = True
        final = bool(pred.z_mean[min(obs.step, pred.z_mean.shape[0] - 1)] >= 1.0 - 1e-9)
        self.frozen_ = self.frozen_ or final
        return PhaseUpdate(pred, final=final, wrist_path=self._wrist_path)

    def complete(self, plan):
        """The plan with all its rows (a re-plan computes only the two it uses; this predicts the
        rest from the same posterior); None before the first plan."""
        if plan is None or np.all(np.isfinite(plan.mean[:, 3:10])):
            return plan
        return self.online_.predict(out_dims=list(self.model_.robot_dims), return_var=False)
