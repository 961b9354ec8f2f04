"""Leave-one-out closed-loop evaluation (same as ``handover-sim loocv``); see --help."""

import sys

from handover_sim.cli import main

if __name__ == "__main__":
    sys.exit(main(["loocv", *sys.argv[1:]]))
