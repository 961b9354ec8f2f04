"""Measurement only (the interaction model is not changed here): the handover LOOCV with the
interaction ProMP's observation model calibrated by `ProMP.fit` instead of the hand-set wrist /
joint noise (3 mm / 3 mrad) and cov_prior = 1e-3.

The policy's `fit_interaction_model` builds ``ProMP(10, cov_prior=1e-3, noise_var=...)``; this
script replaces, in-process, the ProMP it uses by one that leaves both to the calibration and
calibrates on the wrist prefixes the policy observes (``calibrate_dims=[0, 1, 2]``). One process
(workers = 1), so that the replacement is seen by every fold.

    python scripts/measure_handover_calib.py --demos /work/baseline/run/demos.npz --out DIR [--folds 0 1 2]
"""

import argparse
import json
import os

from handover_sim import policy
from handover_sim.experiments.loocv import LoocvConfig, format_table, run_loocv, write_results
from handover_sim.promp import ProMP

CAL = []


class CalibratedProMP(ProMP):
    def __init__(self, n_dofs, *, cov_prior=None, noise_var=None, **kw):
        super().__init__(n_dofs, **kw)  # cov_prior and noise_var left to the calibration

    def fit(self, demos, dt, **kw):
        super().fit(demos, dt, calibrate_dims=[0, 1, 2], **kw)
        CAL.append({"noise_std": [float(v) ** 0.5 for v in self.predict_noise_var_],
                    "kappa": self.prior_strength_, "seconds": self.calibration_["seconds"],
                    "n_evals": self.calibration_["n_evals"], "edge": self.calibration_["edge"]})
        return self


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--demos", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--folds", type=int, nargs="*")
    a = ap.parse_args()
    policy.ProMP = CalibratedProMP
    res = run_loocv(a.demos, LoocvConfig(seed=0), folds=a.folds, workers=1, progress=False)
    os.makedirs(a.out, exist_ok=True)
    write_results(res, a.out, stem="loocv")
    with open(os.path.join(a.out, "calibration.json"), "w") as f:
        json.dump(CAL, f, indent=1)
    print(format_table(res))
    for c in CAL:
        print(c)


if __name__ == "__main__":
    main()
