"""Observing a test trajectory progressively and scoring the predictions (shared by the studies).

:func:`sweep` feeds a test trajectory row by row to the core's online predictor and predicts the whole
trajectory at each requested observed percentage; :func:`rms_error` and :func:`phase_entropy` score a
prediction; :func:`model_summary` and :func:`prediction_band` turn fitted models and predictions into
JSON- and plot-ready values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from handover_sim.errors import ShapeError
from handover_sim.experiments.letters.common import n_rows

__all__ = ["rms_error", "phase_entropy", "Sweep", "sweep", "prediction_band", "model_summary"]


def rms_error(pred: np.ndarray, truth: np.ndarray, rows: slice | np.ndarray | None = None) -> float:
    """RMS Euclidean error between a predicted mean and the ground truth on the same grid.

    ``sqrt(mean_k ||pred[k] - truth[k]||^2)`` over the rows ``rows`` (default: all rows).

    Parameters
    ----------
    pred, truth : (T, D) arrays on the same time grid.
    rows : optional row selection.

    Returns
    -------
    float, in the trajectories' units; NaN if no row is selected.
    """
    pred, truth = np.asarray(pred, float), np.asarray(truth, float)
    if pred.shape != truth.shape:
        raise ShapeError(f"prediction {pred.shape} and truth {truth.shape} must have the same shape")
    e = pred - truth
    if rows is not None:
        e = e[rows]
    if len(e) == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def phase_entropy(weights: np.ndarray) -> float:
    """Shannon entropy (nats) of normalized phase-sample weights p(alpha_j | D) (eq. 19).

    log(S) for a flat posterior over S samples, 0 when one sample has all the weight.
    """
    w = np.asarray(weights, float)
    w = w[w > 0]
    w = w / w.sum()
    return float(-(w * np.log(w)).sum())


@dataclass
class Sweep:
    """Results of observing one test trajectory progressively. Arrays are over the percents."""

    rms: np.ndarray
    rms_unobserved: np.ndarray
    entropy: np.ndarray
    alpha_mean: np.ndarray  # (n_percents, P)
    duration: np.ndarray
    log_evidence: np.ndarray
    kept: dict[float, Any]  # percent -> Prediction for the requested percents
    refused: int = 0  # checkpoints the model refused (observation longer than its longest duration)


def sweep(model: Any, y_obs: np.ndarray, y_true: np.ndarray, dt: float, percents: Sequence[float],
          *, n_samples: int, seed: int, keep: Sequence[float] = ()) -> Sweep:
    """Observe ``y_obs`` row by row and predict the whole trajectory at each percentage.

    Uses the core's online predictor (incremental, eq. 19-26); the prediction is evaluated on the true
    grid (``horizon = T``) and compared with ``y_true``. The phase samples come from ``seed``, so every
    call with the same seed uses the same S samples. If the model refuses an observation (a movement
    longer than the longest duration it allows), that checkpoint and all later ones are NaN and
    counted in ``refused``.
    """
    T = len(y_true)
    # the model's longest movement (s): observations beyond it are refused by the core
    max_rows = int(math.floor(float(getattr(model, "max_duration_", math.inf)) / dt + 1e-9)) + 1 \
        if math.isfinite(float(getattr(model, "max_duration_", math.inf))) else T
    rows = sorted({n_rows(p, T): None for p in percents if n_rows(p, T) <= max_rows})
    by_rows: dict[int, Any] = {}
    online = getattr(model, "online", None)
    if online is not None:
        op = online(n_samples=n_samples, rng=seed)
        want = set(rows)
        for k in range(max(rows, default=0)):
            op.update(y_obs[k])
            if k + 1 in want:
                by_rows[k + 1] = op.predict(horizon=T)
    else:  # batch fallback: the same samples every time (same seed)
        for m in rows:
            by_rows[m] = model.predict(y_obs[:m], dt, n_samples=n_samples, rng=seed, horizon=T)
    n = len(percents)
    out = Sweep(np.empty(n), np.empty(n), np.empty(n), None, np.empty(n), np.empty(n), {})  # type: ignore[arg-type]
    alphas = []
    for i, p in enumerate(percents):
        m = n_rows(p, T)
        pr = by_rows.get(m)
        if pr is None:
            out.rms[i] = out.rms_unobserved[i] = out.entropy[i] = np.nan
            out.duration[i] = out.log_evidence[i] = np.nan
            alphas.append(np.full(np.shape(getattr(model, "mu_alpha_", [0.0])), np.nan))
            out.refused += 1
            continue
        mean = np.asarray(pr.mean)[:T]
        out.rms[i] = rms_error(mean, y_true)
        out.rms_unobserved[i] = rms_error(mean, y_true, slice(m, T))
        w = np.asarray(pr.weights, float)
        out.entropy[i] = phase_entropy(w)
        ps = np.asarray(pr.phase_samples, float).reshape(len(w), -1)
        alphas.append(w @ ps)
        out.duration[i] = float(pr.duration)
        out.log_evidence[i] = float(pr.log_evidence)
        if p in keep:
            out.kept[p] = pr
    out.alpha_mean = np.asarray(alphas)
    return out


def prediction_band(pr: Any, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Copies of a prediction's mean (T, D) and variance (T, D), variances floored at 0."""
    return np.asarray(pr.mean, float)[:T].copy(), np.maximum(np.asarray(pr.var, float)[:T], 0.0)


def model_summary(model: Any) -> dict[str, Any]:
    """Fitted quantities worth keeping in the JSON (whatever the core exposes)."""
    out: dict[str, Any] = {}
    for name in ("noise_var_", "mu_alpha_", "Sigma_alpha_", "n_iter_"):
        if hasattr(model, name):
            out[name.rstrip("_")] = np.asarray(getattr(model, name)).tolist()
    hist = getattr(model, "log_likelihood_history_", None)
    if hist is not None and len(hist):
        out["log_likelihood_first"], out["log_likelihood_last"] = float(hist[0]), float(hist[-1])
        out["n_log_likelihood"] = len(hist)
    return out

