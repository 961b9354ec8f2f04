"""All benchmarks, one after the other: the ProMP core (scripts/bench_promp.py) and the simulator
(scripts/bench_sim.py). Each prints figures and ratios measured in its own run; nothing is asserted.

Usage:  python scripts/bench.py [--quick]
"""

import subprocess
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
quick = "--quick" in sys.argv[1:]
runs = [
    [sys.executable, str(here / "bench_promp.py")] + (["--quick"] if quick else []),
    [sys.executable, str(here / "bench_sim.py")] + (["--repeats", "2"] if quick else []),
]
rc = 0
for cmd in runs:
    print(f"$ {' '.join(Path(c).name if i < 2 else c for i, c in enumerate(cmd))}", flush=True)
    rc |= subprocess.call(cmd)
    print(flush=True)
sys.exit(rc)
