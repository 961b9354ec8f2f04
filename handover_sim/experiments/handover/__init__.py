"""The handover study: leave-one-out closed-loop evaluation of the policies (paper Sec. IV-A.2).

- :mod:`~.config`: :class:`LoocvConfig`, the stress conditions;
- :mod:`~.folds`: one fold (:func:`run_fold`), its seeds, setup, policies and kept artifacts;
- :mod:`~.metrics`: the per-episode record and the summary;
- :mod:`~.report`: table, JSON, CSV;
- :mod:`~.loocv`: all folds in parallel processes, and the ``loocv`` / ``run`` commands;
- :mod:`~.figures`: figures and the video from kept fold artifacts (imports folds, never back).
"""

from handover_sim.experiments.handover.config import SCHEMA, STRESS_CONDITIONS, LoocvConfig, sensor_noise
from handover_sim.experiments.handover.folds import (
    EpisodeArtifact,
    FoldArtifacts,
    FoldResult,
    fold_policy,
    fold_seed,
    method_stream,
    episode_seed,
    fold_setup,
    recorded_trajectories,
    run_fold,
    test_motion,
)
from handover_sim.experiments.handover.loocv import run_loocv, run_loocv_cli, run_main
from handover_sim.experiments.handover.metrics import METRICS, episode_record, summarize
from handover_sim.experiments.handover.report import format_table, write_results

__all__ = [
    "SCHEMA", "STRESS_CONDITIONS", "LoocvConfig", "sensor_noise", "EpisodeArtifact", "FoldArtifacts",
    "FoldResult", "fold_policy", "fold_seed", "method_stream", "episode_seed", "fold_setup", "recorded_trajectories", "run_fold",
    "test_motion", "run_loocv", "run_loocv_cli", "run_main", "METRICS", "episode_record",
    "summarize", "format_table", "write_results",
]
