"""The three letter studies in one run (``handover-sim letters``): configs, seeds, summary file."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from handover_sim.experiments.letters.common import SCHEMA_VERSION, jsonable, seeds, write_json
from handover_sim.experiments.letters.data import LetterDataConfig, TwoPhaseDataConfig
from handover_sim.experiments.letters.missing_data import MissingDataConfig, run_missing_data
from handover_sim.experiments.letters.phase_estimation import PhaseEstimationConfig, run_phase_estimation
from handover_sim.experiments.letters.phase_params import PhaseParamsConfig, run_phase_params

__all__ = ["quick_configs", "run_letters", "format_summary"]


def quick_configs() -> tuple[PhaseEstimationConfig, MissingDataConfig, PhaseParamsConfig]:
    """Small variants (12 train, 6 test letters, every 5 %) for smoke runs and tests."""
    d = LetterDataConfig(n_trajectories=18, n_train=12)
    ps = tuple(range(5, 101, 5))
    return (
        PhaseEstimationConfig(data=d, percents=ps),
        MissingDataConfig(data=d, percents=ps, em_max_iter=50),
        PhaseParamsConfig(data=TwoPhaseDataConfig(letters=d), percents=(10, 50, 90), em_max_iter=20),
    )


def run_letters(out_dir: str | os.PathLike, *, quick: bool = False, seed: int = 0, progress: bool = True
                ) -> dict[str, Any]:
    """Run the three letter experiments (IV-A.1, IV-B, IV-C), writing figures and JSON to ``out_dir``.

    Parameters
    ----------
    out_dir : output folder (created); gets ``phase_estimation.json``, ``missing_data.json``,
        ``phase_params.json``, ``letters_summary.json`` and the PNG figures.
    quick : use :func:`quick_configs` (fewer letters, coarser sweep).
    seed : one integer seed for everything; the three experiments get independent child seeds.
    progress : tqdm progress bars.

    Returns
    -------
    dict with the three experiments' ``summary`` blocks, their JSON paths and the wall times (s).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if quick:
        c1, c2, c3 = quick_configs()
    else:
        c1, c2, c3 = PhaseEstimationConfig(), MissingDataConfig(), PhaseParamsConfig()
    s1, s2, s3 = seeds(seed, 3)
    t0 = time.perf_counter()
    r1 = run_phase_estimation(c1, out, rng=s1, progress=progress)
    r2 = run_missing_data(c2, out, rng=s2, progress=progress)
    r3 = run_phase_params(c3, out, rng=s3, progress=progress)
    summary = {
        "schema": f"handover_sim.letters.summary/{SCHEMA_VERSION}",
        "seed": seed, "quick": quick,
        "phase_estimation": {"json": str(out / "phase_estimation.json"), **r1["summary"],
                             "wall_time_s": r1["wall_time_s"]},
        "missing_data": {"json": str(out / "missing_data.json"), **r2["summary"],
                         "wall_time_s": r2["wall_time_s"]},
        "phase_params": {"json": str(out / "phase_params.json"), **r3["summary"],
                         "wall_time_s": r3["wall_time_s"]},
        "wall_time_s": time.perf_counter() - t0,
    }
    write_json(out / "letters_summary.json", summary)
    if progress:
        print(format_summary(summary))
    return jsonable(summary)


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines of :func:`run_letters`' result."""
    lines = []
    pe = summary["phase_estimation"]["rms"]
    lines.append("IV-A.1 RMS (letter units) at observed %: " +
                 ", ".join(f"{p}%: {v['mean']:.4f} +- {v['std']:.4f}" for p, v in pe.items()))
    md = summary["missing_data"]["rms"]
    for m in ("em", "lstsq"):
        lines.append(f"IV-B   {m:5s} RMS at observed %: " +
                     ", ".join(f"{p}%: {v['mean']:.4f} +- {v['std']:.4f}" for p, v in md[m].items()))
    gr = summary["missing_data"]["gap_reconstruction_rms"]
    lines.append("IV-B   gap reconstruction RMS (training): " +
                 ", ".join(f"{m}: {v['mean']:.4f} +- {v['std']:.4f}" for m, v in gr.items()))
    pp = summary["phase_params"]
    lines.append(f"IV-C   RMS after 30%: two params {pp['two']['mean']:.4f} +- {pp['two']['std']:.4f}, "
                 f"one param {pp['one']['mean']:.4f} +- {pp['one']['std']:.4f} "
                 f"(two better on {100 * pp['two_better_fraction']:.0f}% of tests)")
    lines.append(f"wall time {summary['wall_time_s']:.1f} s")
    return "\n".join(lines)
