"""All benchmarks, one after the other: the ProMP core (scripts/bench_promp.py) and the simulator
(scripts/bench_sim.py, with the episode loop when a demo set is given). Each prints figures, floors
and ratios measured in its own run; nothing is asserted.

Usage:  python scripts/bench.py [--quick] [--demos run/demos.npz]
"""

import subprocess
import sys
from pathlib import Path

here = Path(__file__).resolve().parent
args = sys.argv[1:]
quick = "--quick" in args
demos = args[args.index("--demos") + 1] if "--demos" in args else None
sim = [sys.executable, str(here / "bench_sim.py")] + (["--repeats", "2"] if quick else [])
if demos:
    sim += ["--episodes", demos]
runs = [
    [sys.executable, str(here / "bench_promp.py")] + (["--quick", "--em-iters", "10"] if quick else []),
    sim,
]
rc = 0
for cmd in runs:
    print(f"$ {' '.join(Path(c).name if i < 2 else c for i, c in enumerate(cmd))}", flush=True)
    rc |= subprocess.call(cmd)
    print(flush=True)
sys.exit(rc)
