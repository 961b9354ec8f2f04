#!/usr/bin/env python3
"""The paper's letter experiments (Sec. IV-A.1, IV-B, IV-C); the same as ``handover-sim letters``.

    python scripts/letters.py --out results/letters [--quick] [--seed 0] [--quiet]
"""

from __future__ import annotations

import argparse
import os
import sys

# One BLAS thread: the EM and the predictor factor many small (40 x 40) matrices, for which
# multi-threaded OpenBLAS is up to ~75x slower on a loaded 2-core machine. Must precede numpy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

from handover_sim.experiments.letters.suite import run_letters  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/letters", help="output folder for PNG and JSON")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quick", action="store_true", help="fewer letters, coarser sweep")
    p.add_argument("--quiet", action="store_true", help="no progress bar and no summary")
    a = p.parse_args(argv)
    run_letters(a.out, quick=a.quick, seed=a.seed, progress=not a.quiet)
    return 0


if __name__ == "__main__":
    sys.exit(main())
