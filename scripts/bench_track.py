#!/usr/bin/env python3
"""Cost per control step of the phase tracker (`PhaseTracker.update`, and `predict` of one row).

A 10-DoF ProMP (N = 20 basis functions, the handover's size: wrist x, y, z + 7 joints) fitted to
synthetic demos; the tracker observes the 3 wrist DoFs. Prints the median and 90th percentile of
the wall time per call over a whole movement, for several particle counts, measured in this run.

    python scripts/bench_track.py [--particles 16 32 64 128] [--basis 20]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

from handover_sim.promp import ProMP  # noqa: E402
from handover_sim.promp.track import PhaseTracker  # noqa: E402


def demos(K=15, D=10, dt=0.01, seed=0):
    g = np.random.default_rng(seed)
    out = []
    for _ in range(K):
        n = int(g.uniform(1.5, 2.5) / dt) + 1
        t = np.linspace(0, 1, n)[:, None]
        f = np.arange(1, D + 1)[None, :]
        amp = 1 + 0.1 * g.standard_normal(D)
        out.append(amp * np.sin(np.pi * f * t / 3) + 0.005 * g.standard_normal((n, D)))
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--particles", type=int, nargs="+", default=[16, 32, 64, 128])
    p.add_argument("--basis", type=int, default=20)
    a = p.parse_args(argv)
    dt = 0.01
    ds = demos(dt=dt)
    m = ProMP(10, n_basis=a.basis).fit(ds, dt, max_iter=20)
    Y = ds[0][:, :3]
    print(f"ProMP D=10, N={a.basis}; tracker observes 3 DoFs; {len(Y)} rows at dt={dt}")
    print("wall = perf_counter, cpu = process_time (excludes time the process waited for a core)")
    print("particles  update wall median (ms)  p90 (ms)  cpu median (ms)   predict 1 row, 10 DoFs, var: wall median (ms)")
    for S in a.particles:
        tr = PhaseTracker(m, dims=[0, 1, 2], n_particles=S, rng=0)
        tu, tp, tc = [], [], []
        for k in range(len(Y)):
            c0 = time.process_time()
            t0 = time.perf_counter()
            tr.update(Y[k], dt)
            t1 = time.perf_counter()
            tc.append(time.process_time() - c0)
            tr.predict(steps=[20])
            t2 = time.perf_counter()
            tu.append(t1 - t0)
            tp.append(t2 - t1)
        tu, tp, tc = np.array(tu) * 1e3, np.array(tp) * 1e3, np.array(tc) * 1e3
        print(f"{S:9d}  {np.median(tu):22.3f}  {np.percentile(tu, 90):8.3f}  {np.median(tc):15.3f}   "
              f"{np.median(tp):8.3f}")
    print(f"load average during the run: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    return 0


if __name__ == "__main__":
    sys.exit(main())
