"""The paper's golf-putting experiment (Sec. IV-C, Fig. 1(b) and 12): a scripted putting data set
(:mod:`.data`) and the one-versus-two phase parameters protocol (:mod:`.study`)."""

from handover_sim.experiments.golf.data import PuttingConfig, PuttingSet, make_putts, min_jerk, stroke, x_min_row
from handover_sim.experiments.golf.study import (
    PAPER_CM, PHASE_BASES, PHASE_PROPOSALS, GolfConfig, alignment, format_golf, multi_phase, observed_rows,
    quick_config, run_golf, run_golf_seed)

__all__ = ["PuttingConfig", "PuttingSet", "make_putts", "min_jerk", "stroke", "x_min_row", "GolfConfig",
           "observed_rows", "run_golf_seed", "run_golf", "quick_config", "format_golf", "PAPER_CM", "PHASE_BASES",
           "PHASE_PROPOSALS", "multi_phase", "alignment"]
