"""The letters' Sec. IV-A.1 study under each calibration search of the fit: "sweep" (the default,
every decade) and "climb" (decade steps while the held-out score rises, cheaper), on the data and
seeds of `handover-sim letters --seed S`. Prints the RMS
(mean over the 20 test letters) and the mean relative alpha error at the study's summary percents,
and the warnings the fit raised.

    python scripts/letters_search.py [--searches sweep climb] [--seed 0 | --study-rng N]
"""

from __future__ import annotations

import argparse
import warnings


def main(argv=None) -> int:
    import numpy as np

    from handover_sim.experiments.letters.common import seeds
    from handover_sim.experiments.letters.phase_estimation import PhaseEstimationConfig, run_phase_estimation

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--searches", nargs="+", default=["sweep", "climb"], choices=["sweep", "climb"])
    ap.add_argument("--seed", type=int, default=0, help="the seed of `handover-sim letters --seed S`")
    ap.add_argument("--study-rng", type=int, default=None,
                    help="instead, this int as the study's own rng (another draw of the letters than any --seed)")
    a = ap.parse_args(argv)
    # IV-A.1's child seed, as `handover-sim letters --seed S` gives it
    s1 = seeds(a.seed, 3)[0] if a.study_rng is None else a.study_rng
    for search in a.searches:
        cfg = PhaseEstimationConfig(calibrate_search=search)
        with warnings.catch_warnings(record=True) as wl:
            warnings.simplefilter("always")
            r = run_phase_estimation(cfg, rng=s1, progress=False)
        pct = list(r["percents"])
        err = np.asarray(r["alpha_rel_error_mean"])
        cells = [f"{p:g} %: RMS {r['rms_mean'][pct.index(p)]:.3f}, alpha {100 * err[pct.index(p)]:.1f} %"
                 for p in cfg.summary_percents]
        print(f"IV-A.1, calibrate_search={search!r}: " + "; ".join(cells))
        print(f"  warnings: {sorted({str(w.message)[:160] for w in wl})}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
