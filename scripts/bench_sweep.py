"""The Ray executor's overhead over the local process pool, side by side on the same grid.

Runs the same sweep alternately through the process pool and a local Ray (``--reps`` times each,
fresh folders, one shared demo set made beforehand so that only the tasks are timed), checks that
every run gives the same summary bytes, and prints the medians of the total wall time (executor
start included) and of the task phase, with the Ray / process ratios.

    python scripts/bench_sweep.py --seeds 0 --folds 0 1 2 3 4 5 6 7 --reps 3 --workers 2
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import tempfile
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")


def main() -> None:
    from handover_sim.demos import make_demos
    from handover_sim.experiments.sweep import SweepConfig, run_sweep

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--folds", type=int, nargs="+", default=list(range(8)))
    p.add_argument("--methods", nargs="+", default=None)
    p.add_argument("--n-demos", type=int, default=22)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--demos-dir", default=None, help="folder with seed_<s>.npz to reuse (default: make them)")
    a = p.parse_args()
    os.environ.pop("RAY_ADDRESS", None)

    kw = {} if a.methods is None else {"methods": tuple(a.methods)}
    cfg = SweepConfig(seeds=tuple(a.seeds), folds=tuple(a.folds), n_demos=a.n_demos, **kw)
    root = Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    demos = Path(a.demos_dir) if a.demos_dir else root / "demos"
    for s in cfg.seeds:
        if not (demos / f"seed_{s}.npz").exists():
            make_demos(n=a.n_demos, seed=s, progress=False).save(demos / f"seed_{s}.npz")
    times: dict[str, list[tuple[float, float]]] = {"process": [], "ray": []}
    summaries = set()
    for rep in range(a.reps):
        for ex in ("process", "ray"):
            d = root / f"{ex}_{rep}"
            (d / "demos").mkdir(parents=True)
            for s in cfg.seeds:
                shutil.copy(demos / f"seed_{s}.npz", d / "demos" / f"seed_{s}.npz")
            run_sweep(cfg, d, executor=ex, workers=a.workers, progress=False)
            run = json.loads((d / "sweep_run.json").read_text())
            times[ex].append((run["total_wall_s"], run["tasks_wall_s"]))
            summaries.add((d / "summary.json").read_bytes())
            print(f"rep {rep} {ex:<7}: total {run['total_wall_s']:.1f} s (executor start "
                  f"{run['executor_start_s']:.1f} s), tasks {run['tasks_wall_s']:.1f} s, "
                  f"{run['episodes_run']} episodes, worker CPU {run['task_cpu_s_per_episode']:.2f} s and worker wall "
                  f"{run['task_wall_s_per_episode']:.2f} s per episode", flush=True)
    med = {ex: (statistics.median(t for t, _ in v), statistics.median(t for _, t in v)) for ex, v in times.items()}
    print(f"grid: {len(cfg.seeds)} demo set(s) x {len(cfg.fold_list)} folds x {len(cfg.methods)} methods, "
          f"workers {a.workers}, {a.reps} reps each, alternating")
    for ex, (tot, tasks) in med.items():
        print(f"median {ex:<7}: total {tot:.1f} s, tasks {tasks:.1f} s")
    print(f"ray / process: total {med['ray'][0] / med['process'][0]:.3f}, tasks {med['ray'][1] / med['process'][1]:.3f}")
    print(f"identical summaries across all runs: {len(summaries) == 1}")
    shutil.rmtree(root)


if __name__ == "__main__":
    main()
