#!/usr/bin/env python3
"""Recovery of known phase parameters by the MultiPhase EM (eq. 12-18).

Draws K demos from a known ProMP with a two-parameter phase (eq. 11): w ~ N(mu_w, Sigma_w),
alpha_i ~ N(mu_alpha, Sigma_alpha), y = Psi(z_i(t)) w_i + eps, each demo cut where z_i reaches 1.
Fits a MultiPhase ProMP and prints the per-demo alpha error (vs the constant-rate alphas a linear
phase gives), mu_alpha and Sigma_alpha against the truth.

    python scripts/phase_em_recovery.py [--seeds 0 1 2] [--K 30] [--samples 20] [--spread 0.3]
        [--proposal constrained|posterior|prior]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from handover_sim.experiments.phase_recovery import DT, MU_A, RHO_A, SD_A, make_data, phase_model  # noqa: E402
from handover_sim.promp import ProMP  # noqa: E402


def recovery(seed: int, *, K: int, samples: int, spread: float, proposal: str | None,
             max_iter: int = 100):
    demos, A = make_data(K, seed)
    kw = {} if proposal is None else {"phase_proposal": proposal}
    m = ProMP(2, n_basis=10, phase=phase_model(), n_phase_samples=samples,
              alpha_init_spread=spread, **kw).fit(demos, DT, max_iter=max_iter, rng=seed)
    const = np.array([np.full(2, 1.0 / ((len(y) - 1) * DT)) for y in demos])
    err = np.sqrt(np.mean((m.alphas_ - A) ** 2))
    err_c = np.sqrt(np.mean((const - A) ** 2))
    sd = np.sqrt(np.diag(m.Sigma_alpha_))
    rho = m.Sigma_alpha_[0, 1] / (sd[0] * sd[1])
    return dict(err=err, err_const=err_c, mu=m.mu_alpha_, sd=sd, rho=rho, n_iter=m.n_iter_,
                sample_mean=A.mean(0), sample_sd=A.std(0, ddof=1),
                sample_rho=np.corrcoef(A.T)[0, 1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--K", type=int, default=30)
    p.add_argument("--samples", type=int, default=20)
    p.add_argument("--spread", type=float, default=0.3)
    p.add_argument("--proposal", default=None, help="phase_proposal of the ProMP (default: the core's)")
    a = p.parse_args(argv)
    print(f"truth: mu_alpha {MU_A}, sd {SD_A}, rho {RHO_A}; K={a.K}, S={a.samples}, "
          f"alpha_init_spread={a.spread}, phase_proposal={a.proposal or 'default'}")
    print("seed  alpha_rms_err  const_rate_err  ratio   mu_alpha          sd_alpha          rho    "
          "| sample mean       sample sd         sample rho  iters")
    for s in a.seeds:
        r = recovery(s, K=a.K, samples=a.samples, spread=a.spread, proposal=a.proposal)
        print(f"{s:4d}  {r['err']:.4f}         {r['err_const']:.4f}          {r['err'] / r['err_const']:.3f}   "
              f"{np.array2string(r['mu'], precision=3):16s}  {np.array2string(r['sd'], precision=3):16s}  "
              f"{r['rho']:+.2f}  | {np.array2string(r['sample_mean'], precision=3):16s}  "
              f"{np.array2string(r['sample_sd'], precision=3):16s}  {r['sample_rho']:+.2f}  {r['n_iter']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
