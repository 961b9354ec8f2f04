"""Metrics of one handover episode against the held-out demonstration, and their summary.

Per fold and method (the records of ``folds`` in ``loocv.json``):

- ``outcome``: success or the failure kind (see :mod:`handover_sim.sim.episode`);
- ``joint_rms``: RMS (rad) over the approach, ``t in [0, T_i]`` and the 7 joints, of the measured
  joints minus the taught ones (nominal condition only);
- ``pred_joint_rms``: the same for the mean of the prediction made at the decision (50 cm), over
  the rows it covers (all for the ProMP predictors; from the decision on for the phase tracker,
  which predicts forward only);
- ``grasp_error``: distance (m) of the grasp site from the cup grasp point when the gripper was
  commanded closed;
- ``timing_error``: close command time minus the human's arrival time (s; > 0 is late);
- ``alpha_rel_error``: |posterior-mean alpha - true alpha| / true alpha at the decision (the first
  prediction with 50 cm of wrist motion observed);
- ``coverage``: fraction of the taught joint values (all joints, t in [0, T_i]) inside the decision
  prediction's mean +- 2 sigma;
- ``max_velocity_ratio``, ``limit_clips``: peak |qd| / limit, control steps rate-limited;
- ``correction_start_distance``: grasp site to cup estimate (m) when the terminal correction
  began: how far the ProMP alone brought the gripper;
- ``ik_lag_steps``, ``ik_max_residual``, ``ik_limit_steps`` (task representation, else None): the
  control steps in which the differential IK left the grasp site more than 5 mm from the predicted
  pose, the largest such distance (m), the steps in which a joint was held at its range.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from handover_sim.policy import IK_METRICS, ROBOT_DIMS

__all__ = ["METRICS", "episode_record", "summarize", "stats"]

METRICS = ("joint_rms", "pred_joint_rms", "grasp_error", "timing_error", "alpha_rel_error", "coverage",
           "max_velocity_ratio", "correction_start_distance") + IK_METRICS


def episode_record(res, policy, test, motion, *, fold: int, method: str, condition: str) -> dict[str, Any]:
    """The JSON-ready metrics of one episode.

    Parameters
    ----------
    res : EpisodeResult
    policy : HandoverPolicy
        After the episode (its decision, plan count and correction start).
    test : Demonstration
        The held-out demonstration (ground truth: its taught joints ``q``, (T, 7)).
    motion : HumanMotion
        The human motion the episode ran (its ``t_end`` is the true duration).
    fold, method, condition
        Identify the record.
    """
    alpha_true = 1.0 / motion.t_end
    nominal = condition == "nominal"
    q_true = test.q  # (T, 7)
    T = q_true.shape[0]
    rec: dict[str, Any] = {
        "fold": fold, "method": method, "condition": condition, "outcome": res.outcome,
        "detail": res.detail, "success": res.success, "duration": float(motion.t_end),
        "grasp_error": res.grasp_error,
        "timing_error": None if res.t_close is None else float(res.t_close - motion.t_end),
        "max_velocity_ratio": float(res.max_velocity_ratio), "limit_clips": res.limit_clips,
        "n_plans": int(policy.n_plans_),
        "correction_start_distance": policy.correction_start_error,
        **policy.execution_metrics,
    }
    n = min(T, res.q.shape[0])
    rec["joint_rms"] = float(np.sqrt(np.mean((res.q[:n] - q_true[:n]) ** 2))) if nominal and n == T else None
    dec = policy.decision
    if dec is not None:
        pred = dec["prediction"]
        rec["decision_t"] = float(dec["t"])
        rec["alpha_rel_error"] = float(abs(dec["alpha_mean"] - alpha_true) / alpha_true)
        rec["log_evidence_per_coord"] = float(dec["log_evidence_per_coord"])
        if nominal:
            mu, var = _on_grid(pred, T)
            mu, sd = mu[:, list(ROBOT_DIMS)], np.sqrt(var[:, list(ROBOT_DIMS)])
            # over the rows the prediction covers (the tracker's predicts from the decision on)
            ok = np.all(np.isfinite(mu), axis=1) & np.all(np.isfinite(sd), axis=1)
            rec["pred_joint_rms"] = float(np.sqrt(np.mean((mu[ok] - q_true[ok]) ** 2)))
            rec["coverage"] = float(np.mean(np.abs(q_true[ok] - mu[ok]) <= 2 * sd[ok]))
    for k in ("decision_t", "alpha_rel_error", "log_evidence_per_coord", "pred_joint_rms", "coverage"):
        rec.setdefault(k, None)
    return rec


def _on_grid(pred, T: int) -> tuple[np.ndarray, np.ndarray]:
    """Prediction mean and variance on the first T rows (the last row repeated if shorter)."""
    idx = np.minimum(np.arange(T), pred.mean.shape[0] - 1)
    return pred.mean[idx], pred.var[idx]


def stats(values) -> dict[str, float | None]:
    """Mean, std, median, max, sum and count of the values that are not None."""
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"mean": None, "std": None, "median": None, "max": None, "sum": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "median": float(np.median(v)),
            "max": float(v.max()), "sum": float(v.sum()), "n": int(v.size)}


def summarize(records: list[dict], methods) -> dict[str, Any]:
    """Per method: successes, outcome counts, and mean/std/median of every metric."""
    out = {}
    for m in methods:
        rs = [r for r in records if r["method"] == m]
        outcomes: dict[str, int] = {}
        for r in rs:
            outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
        out[m] = {"n": len(rs), "successes": sum(r["success"] for r in rs), "outcomes": outcomes}
        for k in METRICS:
            out[m][k] = stats(r[k] for r in rs)
        te = [abs(r["timing_error"]) for r in rs if r["timing_error"] is not None]
        out[m]["abs_timing_error"] = stats(te)
    return out
