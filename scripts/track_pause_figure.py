#!/usr/bin/env python3
"""Figure: true phase vs the tracker's estimate (mean +- 2 sd) for a movement with a 1 s pause.

A 3-DoF ProMP (12 basis functions) is fitted to 15 synthetic constant-speed demos (1.6-2.4 s, 1 cm
noise); the test movement runs at alpha = 0.5 /s, pauses 1 s at z = 0.5 and resumes. The plot shows
the true z, the PhaseTracker's z (64 particles, default settings) +- 2 sd, and the paper's
linear-phase online estimate (50 phase samples) for comparison; it prints the phase errors.

    python scripts/track_pause_figure.py [--out results/track_pause.png] [--seed 1]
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


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results/track_pause.png")
    p.add_argument("--seed", type=int, default=1)
    a = p.parse_args(argv)
    g = np.random.default_rng(0)
    demos = []
    for _ in range(15):
        n = int(round(g.uniform(1.6, 2.4) / DT)) + 1
        demos.append(shape(np.linspace(0, 1, n), 1 + 0.1 * g.standard_normal(3))
                     + NOISE * g.standard_normal((n, 3)))
    m = ProMP(3, n_basis=12).fit(demos, DT, max_iter=30)
    alpha = 0.5
    n1, n_p = int(round(0.5 / alpha / DT)), int(round(1.0 / DT))
    z1 = np.arange(n1) * DT * alpha
    n3 = int(round(0.5 / (alpha * DT))) + 1
    z_true = np.concatenate([z1, np.full(n_p, n1 * DT * alpha),
                             np.minimum(n1 * DT * alpha + np.arange(n3) * DT * alpha, 1.0)])
    h = np.random.default_rng(a.seed)
    Y = shape(z_true, 1 + 0.1 * h.standard_normal(3)) + NOISE * h.standard_normal((len(z_true), 3))
    tr = PhaseTracker(m, rng=a.seed)
    st = [tr.update(y, DT) for y in Y]
    z = np.array([s.z_mean for s in st])
    sd = np.array([s.z_sd for s in st])
    op = m.online(n_samples=50, rng=a.seed)
    z_lin = []
    for k, y in enumerate(Y):
        op.update(y)
        z_lin.append(float(op.weights @ np.minimum(op.phase_samples[:, 0] * k * DT, 1.0)))
    z_lin = np.array(z_lin)
    t = np.arange(len(z_true)) * DT
    pause = slice(n1, n1 + n_p)
    print(f"max |z error|: tracker {np.max(np.abs(z - z_true)):.3f} (in the pause "
          f"{np.max(np.abs(z[pause] - z_true[pause])):.3f}), linear-phase online "
          f"{np.max(np.abs(z_lin - z_true)):.3f} (in the pause {np.max(np.abs(z_lin[pause] - z_true[pause])):.3f}); "
          f"true z inside +-2 sd in {np.mean(np.abs(z - z_true) <= 2 * sd + 1e-12):.2f} of the rows")
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from handover_sim._io import atomic_path

    fig, ax = plt.subplots(figsize=(7, 4))
    ax.axvspan(t[n1], t[n1 + n_p - 1], color="0.9", label="pause (1 s)")
    ax.plot(t, z_true, "k-", lw=2, label="true z")
    ax.plot(t, z, "C0-", label="PhaseTracker z (mean)")
    ax.fill_between(t, z - 2 * sd, z + 2 * sd, color="C0", alpha=0.3, label="+- 2 sd")
    ax.plot(t, z_lin, "C3--", label="linear-phase online estimate (eq. 19)")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("phase z")
    ax.legend(loc="lower right", fontsize=8)
    ax.set_title("Phase tracking through a 1 s pause")
    fig.tight_layout()
    os.makedirs(os.path.dirname(a.out) or ".", exist_ok=True)
    with atomic_path(a.out, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=120)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
