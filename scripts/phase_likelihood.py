"""How sharp is the phase likelihood? log p(wrist | alpha) on a grid, per leave-one-out fold.

    python scripts/phase_likelihood.py [--demos results/demos.npz] [--folds 1 4 10]

For each fold the interaction ProMP is learned on the other demos (as in the LOOCV); the held-out
demo's wrist (with 1 mm noise) up to 50 cm of motion is scored for each alpha of a grid. Printed:
the maximising alpha (relative to the true 1 / duration), the width of the region within 2 nats of
the maximum (relative to alpha), the drop 10 % away from the maximum (nats), and the learned
prior's mean and std. This is why 15 samples from the prior are too coarse (README, "refine").
"""

from __future__ import annotations

import argparse

import numpy as np


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--demos", default="results/demos.npz")
    p.add_argument("--folds", type=int, nargs="*", default=None, help="default: all")
    p.add_argument("--points", type=int, default=401, help="grid points over 0.5x-1.6x the true alpha")
    p.add_argument("--representation", default="task", help="the interaction model's (default task, as the CLI)")
    a = p.parse_args(argv)

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_setup
    from handover_sim.policy import WRIST_DIMS, window_length

    demos = DemoSet.load(a.demos)
    cfg = LoocvConfig(representation=a.representation)
    folds = range(len(demos)) if a.folds is None else a.folds
    print(f"{'fold':>4} {'T (s)':>6} {'argmax/true':>11} {'2-nat width':>11} {'drop at +-10%':>15} "
          f"{'prior mean, std (1/s)':>22}")
    widths = []
    for fold in folds:
        _, test, model, _, _ = fold_setup(demos, fold, cfg)
        promp = model.promp
        rng = np.random.default_rng(fold)
        wrist = test.wrist + 0.001 * rng.standard_normal(test.wrist.shape)
        m = window_length(wrist, cfg.observe_distance) or wrist.shape[0]
        a_true = 1.0 / test.duration
        grid = np.linspace(0.5 * a_true, 1.6 * a_true, a.points)
        ll = np.array([promp.predict(wrist[:m], test.dt, dims=list(WRIST_DIMS), alpha=g,
                                     return_var=False, out_dims=[0], steps=[0]).log_evidence for g in grid])
        i = int(np.argmax(ll))
        near = grid[ll >= ll[i] - 2.0]
        width = (near.max() - near.min()) / grid[i]
        widths.append(width)
        drops = [ll[i] - np.interp(grid[i] * f, grid, ll) for f in (0.9, 1.1) if grid[0] <= grid[i] * f <= grid[-1]]
        print(f"{fold:>4} {test.duration:>6.2f} {grid[i] / a_true:>11.3f} {100 * width:>10.1f}% "
              f"{min(drops) if drops else float('nan'):>12.0f} nat "
              f"{promp.mu_alpha_[0]:>11.3f}, {np.sqrt(promp.Sigma_alpha_[0, 0]):.3f}")
    print(f"median 2-nat width: {100 * np.median(widths):.1f} % of alpha")


if __name__ == "__main__":
    main()
