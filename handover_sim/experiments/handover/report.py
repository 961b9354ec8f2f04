"""Results files of the handover LOOCV: the table, ``loocv.json`` (deterministic), timing, CSV."""

from __future__ import annotations

import csv
import io
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.experiments.handover.metrics import METRICS

__all__ = ["RESULT_KEYS", "format_table", "format_models", "summarize_models", "write_results",
           "format_stress_summary", "write_stress_summary", "format_comparison", "write_text", "rounded"]

#: the keys of a LOOCV result written to ``<stem>.json`` (``timing`` goes to its own file)
RESULT_KEYS = ("schema", "config", "demos", "folds", "models", "summary")


def format_table(result: dict[str, Any]) -> str:
    """The summary as a fixed-width text table (mean +- std per method)."""
    s = result["summary"]
    timing = result.get("timing", {})

    def ms(st, scale=1.0, fmt="{:.3f}"):
        if st["mean"] is None:
            return "-"
        return (fmt + " +- " + fmt).format(st["mean"] * scale, st["std"] * scale)

    head = f"{'method':<18} {'success':>8} {'joint RMS (rad)':>17} {'pred RMS (rad)':>17} " \
           f"{'grasp err (cm)':>15} {'grasp med':>9} {'timing err (s)':>16} {'alpha err med':>13} " \
           f"{'coverage':>15} {'ms/update':>9}"
    c = result["config"]
    lines = [f"condition: {c['condition']}, representation: {c.get('representation', 'joint')}, "
             f"terminal correction: {'on' if c.get('terminal_correction', True) else 'off'}", head, "-" * len(head)]
    for m, st in s.items():
        a = st["alpha_rel_error"]["median"]
        t = timing.get(m, {}).get("policy_ms_median")
        lines.append(
            f"{m:<18} {st['successes']:>3}/{st['n']:<4} {ms(st['joint_rms']):>17} {ms(st['pred_joint_rms']):>17} "
            f"{ms(st['grasp_error'], 100, '{:.2f}'):>15} {_cm(st['grasp_error']['median']):>9} "
            f"{ms(st['timing_error'], 1, '{:.2f}'):>16} "
            f"{'-' if a is None else f'{100 * a:.1f}%':>13} {ms(st['coverage'], 1, '{:.2f}'):>15} "
            f"{'-' if t is None else f'{t:.2f}':>9}")
        if st["outcomes"].keys() - {"success"}:
            lines.append(f"{'':<18} outcomes: {st['outcomes']}")
        if st.get("ik_lag_steps", {}).get("n"):  # differential IK: the steps it could not follow
            lines.append(f"{'':<18} IK: {st['ik_lag_steps']['sum']:.0f} steps > 5 mm behind the predicted pose, "
                         f"{st['ik_limit_steps']['sum']:.0f} at a joint range, largest lag "
                         f"{_cm(st['ik_max_residual']['max'])} cm")
    line = format_models(summarize_models(result.get("models")), where='loocv.json, "models"')
    if line:
        lines.append(line)
    return "\n".join(lines)


def summarize_models(models) -> dict[str, Any] | None:
    """The ranges of the folds' observation models (`folds.model_record` dicts; None entries are
    skipped): how many folds and how many calibrated, the wrist noise (mm) and prior strength
    ranges, and how many folds' searches ended at a range's edge or raised a refit noise. None
    without records."""
    models = [m for m in models or [] if m is not None]
    if not models:
        return None
    w = np.array([m["wrist_noise_mm"] for m in models])
    k = np.array([m["prior_strength"] for m in models])
    return {"n_folds": len(models), "calibrated": int(sum(bool(m["calibrated"]) for m in models)),
            "wrist_noise_mm": [float(w.min()), float(w.max())], "prior_strength": [float(k.min()), float(k.max())],
            "calibration_edge": int(sum(bool(m["calibration_edge"]) for m in models)),
            "spread_raised": int(sum(bool(m["spread_raised"]) for m in models))}


def format_models(summary: dict[str, Any] | None, *, where: str) -> str | None:
    """`summarize_models`' ranges as one line; ``where`` names the file that holds the records."""
    if not summary:
        return None
    n, cal = summary["n_folds"], summary["calibrated"]
    kind = "calibrated" if cal == n else "hand-set" if not cal else "mixed"
    (w0, w1), (k0, k1) = summary["wrist_noise_mm"], summary["prior_strength"]
    return (f"observation model ({kind}, {n} folds): wrist noise {w0:.2f}-{w1:.2f} mm, prior strength "
            f"{k0:.3g}-{k1:.3g}; a search at the edge of its range on {summary['calibration_edge']} fold(s), "
            f"refit noise raised for a wide prior on {summary['spread_raised']} ({where})")


def _cm(x) -> str:
    return "-" if x is None else f"{100 * x:.2f}"


def rounded(obj, sig: int = 6):
    """Floats rounded to ``sig`` significant digits, recursively (for the results JSON)."""
    if isinstance(obj, float):
        return float(f"{obj:.{sig}g}") if np.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: rounded(v, sig) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [rounded(v, sig) for v in obj]
    return obj


def format_comparison(results: dict[str, dict]) -> str:
    """Successes and median grasp error per method (rows) for several LOOCV results (columns,
    label -> result), e.g. the representations side by side."""
    labels = list(results)
    methods = list(next(iter(results.values()))["summary"])
    lines = ["successes (median grasp error, cm) per method: " + ", ".join(
        f"{k}: terminal correction {'on' if r['config'].get('terminal_correction') else 'off'}"
        for k, r in results.items())]
    lines.append(f"{'method':<18} " + " ".join(f"{k:>22}" for k in labels))
    for m in methods:
        cells = []
        for k in labels:
            st = results[k]["summary"].get(m)
            cells.append("-" if st is None else f"{st['successes']}/{st['n']} ({_cm(st['grasp_error']['median'])})")
        lines.append(f"{m:<18} " + " ".join(f"{c:>22}" for c in cells))
    return "\n".join(lines)


def write_text(path, text: str) -> Path:
    """Write ``text`` to ``path`` atomically."""
    _atomic_write(Path(path), text)
    return Path(path)


def _atomic_write(path: Path, text: str) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_results(result: dict[str, Any], out_dir: str | os.PathLike, *, stem: str = "loocv") -> dict[str, Path]:
    """Write ``<stem>.json`` (deterministic), ``<stem>_timing.json``, ``<stem>.csv``, ``<stem>.txt``.

    The metrics in the JSON are rounded to 6 significant digits, for reading; the records are
    bit-identical for any number of workers (see ``run_fold``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    det = {k: (rounded(result[k]) if k in ("folds", "models", "summary") else result[k]) for k in RESULT_KEYS
           if k in result}
    paths = {"json": out / f"{stem}.json", "timing": out / f"{stem}_timing.json",
             "csv": out / f"{stem}.csv", "table": out / f"{stem}.txt"}
    _atomic_write(paths["json"], json.dumps(det, indent=1, sort_keys=True))
    _atomic_write(paths["timing"], json.dumps({"config": result["config"], "timing": result["timing"]}, indent=1))
    buf = io.StringIO()
    cols = ["fold", "method", "condition", "outcome", "success", "duration", *METRICS, "timing_error",
            "decision_t", "log_evidence_per_coord", "limit_clips", "n_plans", "detail"]
    cols = list(dict.fromkeys(cols))
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore")
    w.writeheader()
    for r in result["folds"]:
        w.writerow(r)
    _atomic_write(paths["csv"], buf.getvalue())
    _atomic_write(paths["table"], format_table(result) + "\n")
    return paths


def format_stress_summary(results: dict[str, dict]) -> str:
    """Success counts per condition (rows) and method (columns)."""
    rows = {c: {m: f"{s['successes']}/{s['n']}" for m, s in r["summary"].items()} for c, r in results.items()}
    lines = ["success rate per condition and method"]
    methods = list(next(iter(results.values()))["summary"])
    lines.append(f"{'condition':<24} " + " ".join(f"{m:>18}" for m in methods))
    for c, row in rows.items():
        lines.append(f"{c:<24} " + " ".join(f"{row[m]:>18}" for m in methods))
    return "\n".join(lines)


def write_stress_summary(results: dict[str, dict], out_dir) -> Path:
    """Write ``stress_summary.txt`` (:func:`format_stress_summary`)."""
    path = Path(out_dir) / "stress_summary.txt"
    _atomic_write(path, format_stress_summary(results) + "\n")
    return path
