"""An mp4 of one LOOCV fold's closed-loop handover, with the observed wrist path (blue) and the
predicted grasp-site path (red) drawn in the scene.

Usage:  python scripts/render_video.py [--demos data/demos.npz] [--fold 10] [--method online-continuous]
                                        [--representation task] [--out results/handover.mp4] [--camera overview]

The fold's LOOCV runs as ``handover-sim loocv`` runs it (the same default representation, the
calibrated observation model), so the episode is the LOOCV's.
"""

import argparse

from handover_sim.demos import DemoSet, ensure_demos
from handover_sim.experiments.handover import LoocvConfig, run_fold
from handover_sim.experiments.handover.figures import render_fold_video
from handover_sim.policy import POLICY_NAMES

p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
p.add_argument("--demos", default="data/demos.npz")
p.add_argument("--fold", type=int, default=10)
p.add_argument("--method", default="online-continuous", choices=POLICY_NAMES)
p.add_argument("--representation", default="task", help="as handover-sim loocv's (default task)")
p.add_argument("--out", default="results/handover.mp4")
p.add_argument("--camera", default="overview")
p.add_argument("--width", type=int, default=640)
p.add_argument("--height", type=int, default=480)
a = p.parse_args()
demos = DemoSet.load(ensure_demos(a.demos).path)
cfg = LoocvConfig(representation=a.representation)
art = run_fold(demos, a.fold, cfg, keep_artifacts=True).artifacts  # the fold's model, as the LOOCV's
path = render_fold_video(art, a.out, config=cfg, method=a.method, camera=a.camera, width=a.width, height=a.height)
print(f"wrote {path}")
