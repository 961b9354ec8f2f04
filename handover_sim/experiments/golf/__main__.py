"""``python -m handover_sim.experiments.golf``: the golf-putting experiment with its model options.

``handover-sim golf --out DIR`` runs the defaults; this entry point also sets the two-parameter
model's time basis, EM proposal and calibration, and the seeds::

    python -m handover_sim.experiments.golf --out DIR [--quick] [--seeds 0 1 2 3 4]
        [--phase-basis t_max|durations] [--phase-width W] [--em-phase-proposal constrained|posterior|prior]
        [--no-calibrate]
"""

from __future__ import annotations

import argparse
import dataclasses
import sys


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    from handover_sim.experiments.golf.study import (
        PHASE_BASES, PHASE_PROPOSALS, GolfConfig, quick_config, run_golf)

    p = argparse.ArgumentParser(prog="python -m handover_sim.experiments.golf", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/golf")
    p.add_argument("--quick", action="store_true", help="the smoke-run configuration")
    p.add_argument("--seeds", type=int, nargs="+", default=None)
    p.add_argument("--phase-basis", choices=PHASE_BASES, default="t_max")
    p.add_argument("--phase-width", type=float, default=None, help="std of the time basis, units of its span")
    p.add_argument("--em-phase-proposal", choices=PHASE_PROPOSALS, default="constrained")
    p.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--quiet", action="store_true")
    a = p.parse_args(argv)
    base = quick_config() if a.quick else GolfConfig()
    over = dict(phase_basis=a.phase_basis, phase_width=a.phase_width, em_phase_proposal=a.em_phase_proposal,
                calibrate=a.calibrate)
    if a.seeds is not None:
        over["seeds"] = tuple(a.seeds)
    cfg = dataclasses.replace(base, **over)
    with threadpool_limits(limits=1):  # many small matrices: one BLAS thread is several times faster
        run_golf(a.out, config=cfg, progress=not a.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
