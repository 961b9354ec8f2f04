#!/usr/bin/env python3
"""Sec. IV-C (one vs two phase parameters) of the letters experiment over several seeds.

Calls ``handover_sim.experiments.letters.run_phase_params`` once per seed and prints, per seed and
over seeds (mean and sample std), the RMS at the observed percentage for one and two phase
parameters, and the fitted two-parameter Sigma_alpha.

    python scripts/phase_params_seeds.py [--seeds 0 1 2 3 4] [--paper-settings] [--phase-basis t_max|durations]
        [--phase-width W] [--no-calibrate] [--out results/phase_params_seeds.json]

``--paper-settings`` keeps the experiment's own EM settings (S = 50, alpha_init_spread = 1.0);
without it the core's defaults are used (S = 20, alpha_init_spread = 0.3). ``--phase-basis`` and
``--phase-width`` place the two-parameter model's time basis (see ``PhaseParamsConfig``);
``--no-calibrate`` fits both models with ``calibrate=False`` (the paper's inference).
"""

from __future__ import annotations

import argparse
import json
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from handover_sim.experiments.letters import PhaseParamsConfig, run_phase_params  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--paper-settings", action="store_true")
    p.add_argument("--phase-basis", choices=("t_max", "durations"), default="t_max")
    p.add_argument("--phase-width", type=float, default=None)
    p.add_argument("--calibrate", action=argparse.BooleanOptionalAction, default=True)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    opts = dict(phase_basis=a.phase_basis, phase_width=a.phase_width, calibrate=a.calibrate)
    cfg = PhaseParamsConfig(**opts) if a.paper_settings else PhaseParamsConfig(
        em_phase_samples=20, em_alpha_init_spread=None, **opts)
    rows = []
    for s in a.seeds:
        r = run_phase_params(cfg, None, rng=s, progress=False)
        one, two = r["summary"]["one"]["mean"], r["summary"]["two"]["mean"]
        rows.append({"seed": s, "one": one, "two": two, "two_better_fraction": r["summary"]["two_better_fraction"],
                     "model_two": r["model"]["two"]})
        print(f"seed {s}: rms one {one:.4f}  two {two:.4f}  two better in {r['summary']['two_better_fraction']:.2f} "
              f"of tests; two-param model {json.dumps(r['model']['two'])[:200]}", flush=True)
    one = np.array([r["one"] for r in rows])
    two = np.array([r["two"] for r in rows])
    print(f"over {len(rows)} seeds: one {one.mean():.4f} +- {one.std(ddof=1):.4f}, two {two.mean():.4f} +- "
          f"{two.std(ddof=1):.4f}; two < one in {int((two < one).sum())}/{len(rows)} seeds")
    if a.out:
        from handover_sim._io import atomic_path
        with atomic_path(a.out) as tmp, open(tmp, "w") as f:
            json.dump({"seeds": rows, "settings": "paper" if a.paper_settings else "core defaults",
                       "phase_basis": a.phase_basis, "phase_width": a.phase_width, "calibrate": a.calibrate},
                      f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
