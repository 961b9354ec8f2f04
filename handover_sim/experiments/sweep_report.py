"""The summary of a sweep: success rates with 95 % intervals, paired differences, JSON, CSV, figure.

The unit of replication is the demo set: the README shows a method's success moving between demo
sets (19/22 on one, 14/22 on another), so the 22 episodes of one set are not independent draws of
the method's success rate. The interval reported first is therefore a **cluster (demo-set)
percentile bootstrap**: resample the demo sets with replacement, pool their episodes, take the
2.5 and 97.5 percentiles of the pooled rate over ``B = 10000`` resamples (a fixed generator, so the
summary is a deterministic function of the records). It needs at least two demo sets, and it
collapses to a point when every set has the same rate (22/22 everywhere), where it says nothing
about the rate beyond the sets seen. The **Wilson score interval** over all episodes is given
beside it: it treats episodes as independent, which understates the uncertainty when the sets
differ, but it stays honest at 0 % and 100 % and with one set. Read the wider of the two.

Paired differences compare two methods on the same episodes (same demo set, fold and condition,
hence the same learned model, human motion and sensor noise): the mean of success_a - success_b
with the same cluster bootstrap, the discordant counts, and McNemar's exact two-sided p-value
(binomial on the discordant pairs; it, too, treats episodes as independent).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import asdict
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.experiments.handover.report import format_models, summarize_models

__all__ = ["SCHEMA", "BOOTSTRAP_B", "BOOTSTRAP_SEED", "summarize", "write_summary", "format_table",
           "wilson_interval", "cluster_bootstrap"]

SCHEMA = "handover_sim.sweep/1"
BOOTSTRAP_B = 10000
BOOTSTRAP_SEED = 2015
_Z95 = 1.959963984540054  # standard normal 97.5 % quantile


def wilson_interval(k: int, n: int, z: float = _Z95) -> tuple[float, float] | None:
    """Wilson score interval of a binomial proportion k/n (None for n = 0)."""
    if n == 0:
        return None
    p = k / n
    den = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


def cluster_bootstrap(sums: np.ndarray, counts: np.ndarray, *, b: int = BOOTSTRAP_B,
                      seed: int = BOOTSTRAP_SEED) -> tuple[float, float] | None:
    """95 % percentile interval of sum(sums) / sum(counts) resampling the clusters (demo sets).

    Parameters
    ----------
    sums, counts : (G,) arrays
        Per demo set: the sum of the episode values (successes, or paired differences) and the
        number of episodes.

    Returns
    -------
    (lo, hi) or None with fewer than two clusters.
    """
    sums, counts = np.asarray(sums, float), np.asarray(counts, float)
    if sums.size < 2 or counts.sum() == 0:
        return None
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, sums.size, size=(b, sums.size))
    num, den = sums[idx].sum(axis=1), counts[idx].sum(axis=1)
    ok = den > 0
    stats = num[ok] / den[ok]
    lo, hi = np.percentile(stats, [2.5, 97.5])
    return float(lo), float(hi)


def _mcnemar_p(a_only: int, b_only: int) -> float:
    n = a_only + b_only
    if n == 0:
        return 1.0
    from scipy.stats import binomtest

    return float(binomtest(min(a_only, b_only), n, 0.5).pvalue)


def _rounded(obj, sig: int = 6):
    if isinstance(obj, float):
        return float(f"{obj:.{sig}g}") if math.isfinite(obj) else obj
    if isinstance(obj, dict):
        return {k: _rounded(v, sig) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_rounded(v, sig) for v in obj]
    return obj


def summarize(config, task_results: list[dict]) -> dict[str, Any]:
    """The summary of a sweep from its task files (a deterministic function of the records).

    Parameters
    ----------
    config : SweepConfig
    task_results : list of dict
        The task files' contents, in the grid's order.
    """
    ok = [t for t in task_results if t["status"] == "ok"]
    failed = [t for t in task_results if t["status"] != "ok"]
    # success[(condition, method)][seed][fold] = bool
    success: dict[tuple[str, str], dict[int, dict[int, bool]]] = {}
    outcomes: dict[tuple[str, str], dict[str, int]] = {}
    for t in ok:
        s, c, f = t["task"]["seed"], t["task"]["condition"], t["task"]["fold"]
        for r in t["records"]:
            success.setdefault((c, r["method"]), {}).setdefault(s, {})[f] = bool(r["success"])
            o = outcomes.setdefault((c, r["method"]), {})
            o[r["outcome"]] = o.get(r["outcome"], 0) + 1

    cells = []
    for c in config.conditions:
        for m in config.methods:
            per_seed = success.get((c, m), {})
            seeds = sorted(per_seed)
            k = np.array([sum(per_seed[s].values()) for s in seeds], dtype=float)
            n = np.array([len(per_seed[s]) for s in seeds], dtype=float)
            n_ep, k_tot = int(n.sum()), int(k.sum())
            w = wilson_interval(k_tot, n_ep)
            bs = cluster_bootstrap(k, n)
            cells.append({
                "condition": c, "method": m, "n_demo_sets": len(seeds), "n_episodes": n_ep,
                "successes": k_tot, "rate": (k_tot / n_ep) if n_ep else None,
                "ci95_bootstrap_sets": None if bs is None else list(bs),
                "ci95_wilson": None if w is None else list(w),
                "per_seed": {str(s): [int(kk), int(nn)] for s, kk, nn in zip(seeds, k, n)},
                "outcomes": dict(sorted(outcomes.get((c, m), {}).items())),
            })

    paired = []
    for c in config.conditions:
        for a, b in combinations(config.methods, 2):
            sa, sb = success.get((c, a), {}), success.get((c, b), {})
            sums, counts, a_only, b_only = [], [], 0, 0
            for s in sorted(set(sa) & set(sb)):
                folds = sorted(set(sa[s]) & set(sb[s]))
                d = [int(sa[s][f]) - int(sb[s][f]) for f in folds]
                sums.append(sum(d))
                counts.append(len(d))
                a_only += sum(x == 1 for x in d)
                b_only += sum(x == -1 for x in d)
            n_pairs = int(sum(counts))
            bs = cluster_bootstrap(np.array(sums), np.array(counts))
            paired.append({
                "condition": c, "a": a, "b": b, "n_pairs": n_pairs,
                "mean_diff": (sum(sums) / n_pairs) if n_pairs else None,
                "ci95_bootstrap_sets": None if bs is None else list(bs),
                "a_only": int(a_only), "b_only": int(b_only),
                "mcnemar_p": _mcnemar_p(a_only, b_only) if n_pairs else None,
            })

    # the folds' observation models per condition (a fold's conditions share its model, but for a
    # condition that changes what the model is fitted from, as noise_1cm does; task files made
    # before the record was kept have none)
    models = {c: [t["model"] for t in ok if t["task"]["condition"] == c and t.get("model")]
              for c in config.conditions}
    return _rounded({
        "schema": SCHEMA,
        "models": {c: summarize_models(ms) for c, ms in models.items() if ms},
        "config": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(config).items()},
        "loocv_config": ok[0]["loocv_config"] if ok else None,
        "interval": {"primary": "cluster percentile bootstrap over demo sets", "B": BOOTSTRAP_B,
                     "generator_seed": BOOTSTRAP_SEED, "also": "Wilson score over pooled episodes"},
        "n_tasks": len(task_results), "n_failed_tasks": len(failed),
        "failed_tasks": [{"id": t["task"]["id"], "error_type": t["error"]["type"],
                          "message": t["error"]["message"]} for t in failed],
        "cells": cells, "paired": paired,
    })


def _ci(v) -> str:
    return "-" if v is None else f"[{100 * v[0]:.1f}, {100 * v[1]:.1f}]"


def format_table(summary: dict) -> str:
    """Success per condition and method, with both intervals, as a fixed-width text table."""
    head = f"{'condition':<24} {'method':<18} {'success':>11} {'rate':>7} {'95% boot (sets)':>16} " \
           f"{'95% Wilson':>14} {'sets':>4}"
    lines = [head, "-" * len(head)]
    for cell in summary["cells"]:
        rate = "-" if cell["rate"] is None else f"{100 * cell['rate']:.1f}%"
        lines.append(f"{cell['condition']:<24} {cell['method']:<18} "
                     f"{cell['successes']:>5}/{cell['n_episodes']:<5} {rate:>7} "
                     f"{_ci(cell['ci95_bootstrap_sets']):>16} {_ci(cell['ci95_wilson']):>14} "
                     f"{cell['n_demo_sets']:>4}")
    if summary["paired"]:
        lines += ["", "paired differences (success a - b on the same episodes)"]
        for p in summary["paired"]:
            md = "-" if p["mean_diff"] is None else f"{100 * p['mean_diff']:+.1f} pp"
            pv = "-" if p["mcnemar_p"] is None else f"{p['mcnemar_p']:.3g}"
            lines.append(f"{p['condition']:<24} {p['a']} - {p['b']}: {md} "
                         f"{_ci(p['ci95_bootstrap_sets'])} (a only {p['a_only']}, b only {p['b_only']}, "
                         f"n {p['n_pairs']}, McNemar p {pv})")
    for c, m in (summary.get("models") or {}).items():
        lines.append(f"{c}: " + format_models(m, where='tasks/*.json, "model"'))
    if summary["n_failed_tasks"]:
        lines += ["", f"{summary['n_failed_tasks']} failed task(s):"]
        lines += [f"  {f['id']}: {f['error_type']}: {f['message']}" for f in summary["failed_tasks"]]
    return "\n".join(lines)


def _csv(rows: list[dict], cols: list[str]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def write_summary(summary: dict, out_dir: str | os.PathLike) -> dict[str, Path]:
    """Write ``summary.json``, ``summary.csv``, ``paired.csv``, ``summary.txt`` and ``summary.png``."""
    out = Path(out_dir)
    paths = {k: out / n for k, n in (("json", "summary.json"), ("csv", "summary.csv"), ("paired", "paired.csv"),
                                     ("table", "summary.txt"), ("figure", "summary.png"))}
    with atomic_path(paths["json"]) as tmp:
        tmp.write_text(json.dumps(summary, indent=1, sort_keys=True) + "\n")
    rows = []
    for c in summary["cells"]:
        bs, w = c["ci95_bootstrap_sets"] or [None, None], c["ci95_wilson"] or [None, None]
        rows.append({**c, "schema": summary["schema"], "boot_lo": bs[0], "boot_hi": bs[1],
                     "wilson_lo": w[0], "wilson_hi": w[1]})
    with atomic_path(paths["csv"]) as tmp:
        tmp.write_text(_csv(rows, ["schema", "condition", "method", "n_demo_sets", "n_episodes", "successes",
                                   "rate", "boot_lo", "boot_hi", "wilson_lo", "wilson_hi"]))
    prow = [{**p, "schema": summary["schema"], "boot_lo": (p["ci95_bootstrap_sets"] or [None, None])[0],
             "boot_hi": (p["ci95_bootstrap_sets"] or [None, None])[1]} for p in summary["paired"]]
    with atomic_path(paths["paired"]) as tmp:
        tmp.write_text(_csv(prow, ["schema", "condition", "a", "b", "n_pairs", "mean_diff", "boot_lo", "boot_hi",
                                   "a_only", "b_only", "mcnemar_p"]))
    with atomic_path(paths["table"]) as tmp:
        tmp.write_text(format_table(summary) + "\n")
    _figure(summary, paths["figure"])
    return paths


def _figure(summary: dict, path: Path) -> None:
    """Success rate per method, one panel per condition: pooled rate, its interval, each set's rate."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    conds = list(dict.fromkeys(c["condition"] for c in summary["cells"]))
    methods = list(dict.fromkeys(c["method"] for c in summary["cells"]))
    fig, axes = plt.subplots(1, len(conds), figsize=(1.2 + 1.6 * len(methods) * len(conds), 3.6),
                             squeeze=False, sharey=True)
    for ax, cond in zip(axes[0], conds):
        for i, m in enumerate(methods):
            cell = next(c for c in summary["cells"] if c["condition"] == cond and c["method"] == m)
            if cell["rate"] is None:
                continue
            rates = [k / n for k, n in cell["per_seed"].values() if n]
            ax.scatter(np.full(len(rates), i - 0.15), rates, s=10, color="0.6", zorder=2,
                       label="one demo set" if i == 0 else None)
            for off, key, col, lab in ((0.05, "ci95_bootstrap_sets", "C0", "95 % bootstrap over sets"),
                                       (0.2, "ci95_wilson", "C1", "95 % Wilson")):
                ci = cell[key]
                if ci is not None:
                    ax.errorbar(i + off, cell["rate"], yerr=[[cell["rate"] - ci[0]], [ci[1] - cell["rate"]]],
                                fmt="o", color=col, capsize=3, ms=4, label=lab if i == 0 else None)
        ax.set_xticks(range(len(methods)), methods, rotation=30, ha="right", fontsize=8)
        ax.set_title(cond, fontsize=9)
        ax.set_ylim(-0.05, 1.05)
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel("success rate")
    axes[0][0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, metadata={"Software": None})
    plt.close(fig)
