#!/usr/bin/env python3
"""Phase error of PhaseTracker vs the paper's linear-phase online estimate (eq. 19) on three kinds of
movement: constant speed, a 1 s pause at z = 0.5, and a speed change (second half 1.75 x slower).

Same synthetic 3-DoF ProMP as scripts/track_pause_figure.py; test movements at alpha = 0.5 /s with
their own shape draw per seed. Prints, per scenario, the mean over seeds of the max and the mean
|z_est - z_true| over the rows, and the fraction of rows with the true z inside the tracker's +-2 sd.

    python scripts/track_compare.py [--seeds 1 2 3 4 5] [--particles 64] [--trace]
"""

from __future__ import annotations

import argparse
import os
import sys

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from handover_sim.promp import ProMP  # noqa: E402
from handover_sim.promp.track import PhaseTracker  # noqa: E402

DT, NOISE = 0.02, 0.01


def shape(z, amp):
    return np.stack([amp[0] * np.sin(2 * np.pi * z), amp[1] * np.cos(np.pi * z), amp[2] * z ** 2], 1)


def profiles(alpha=0.5):
    n1 = int(round(0.5 / alpha / DT))
    z1 = np.arange(n1) * DT * alpha
    zc = np.minimum(np.arange(int(round(1 / alpha / DT)) + 1) * DT * alpha, 1.0)
    n3 = int(round(0.5 / (alpha * DT))) + 1
    zp = np.concatenate([z1, np.full(int(round(1.0 / DT)), n1 * DT * alpha),
                         np.minimum(n1 * DT * alpha + np.arange(n3) * DT * alpha, 1.0)])
    a2 = alpha / 1.75
    n2 = int(round(0.5 / a2 / DT)) + 1
    zs = np.minimum(np.concatenate([z1, n1 * DT * alpha + np.arange(n2) * DT * a2]), 1.0)
    return {"constant speed": zc, "1 s pause": zp, "speed change (1.75x slower)": zs}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    p.add_argument("--particles", type=int, default=64)
    p.add_argument("--trace", action="store_true",
                   help="also print the tracker's z, its sd and |error| every 5th row of the pause, first seed")
    a = p.parse_args(argv)
    g = np.random.default_rng(0)
    demos = []
    for _ in range(15):
        n = int(round(g.uniform(1.6, 2.4) / DT)) + 1
        demos.append(shape(np.linspace(0, 1, n), 1 + 0.1 * g.standard_normal(3))
                     + NOISE * g.standard_normal((n, 3)))
    m = ProMP(3, n_basis=12).fit(demos, DT, max_iter=30)
    print(f"{'scenario':30s} {'tracker max':>12s} {'mean':>7s} {'in 2sd':>7s}   {'linear max':>10s} {'mean':>7s}")
    for name, zt in profiles().items():
        r = []
        for s in a.seeds:
            h = np.random.default_rng(s)
            Y = shape(zt, 1 + 0.1 * h.standard_normal(3)) + NOISE * h.standard_normal((len(zt), 3))
            tr = PhaseTracker(m, n_particles=a.particles, rng=s)
            st = [tr.update(y, DT) for y in Y]
            if a.trace and name == "1 s pause" and s == a.seeds[0]:
                print(f"  trace, seed {s}: row, true z, z, z sd, |error|, p(stopped)")
                for k in range(0, len(Y), 5):
                    x = st[k]
                    print(f"  {k:4d} {zt[k]:.3f} {x.z_mean:.4f} {x.z_sd:.5f} {abs(x.z_mean - zt[k]):.4f} "
                          f"{x.p_stopped:.2f}")
            z = np.array([x.z_mean for x in st])
            sd = np.array([x.z_sd for x in st])
            op = m.online(n_samples=50, rng=s)
            zl = []
            for k, y in enumerate(Y):
                op.update(y)
                zl.append(float(op.weights @ np.minimum(op.phase_samples[:, 0] * k * DT, 1.0)))
            e, el = np.abs(z - zt), np.abs(np.array(zl) - zt)
            r.append((e.max(), e.mean(), np.mean(e <= 2 * sd + 1e-12), el.max(), el.mean()))
        r = np.array(r).mean(axis=0)
        print(f"{name:30s} {r[0]:12.3f} {r[1]:7.3f} {r[2]:7.2f}   {r[3]:10.3f} {r[4]:7.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
