"""Speed of the ProMP core at the handover's problem size, fast path vs the literal oracle.

Usage:  python scripts/bench_promp.py [--quick]

Prints medians (ms or s) and fast/literal ratios measured in this one run, on one core
(OPENBLAS_NUM_THREADS=1 is set before numpy loads). Problem: D = 10 (3 observed wrist DoFs + 7
robot joints), N = 20, 22 demos of ~300 steps at dt = 0.01 s, S = 50 phase samples, 200 observed
steps, 400 predicted steps. The literal oracle (tests/oracle_promp.py) builds the paper's full
matrices; where it would take minutes its time is measured on a subset and scaled linearly (said
so in the output).
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import oracle_promp as O  # noqa: E402

from handover_sim.promp import MultiPhase, ProMP  # noqa: E402

D, N, DT = 10, 20, 0.01


def data(seed=0, K=22):
    rng = np.random.default_rng(seed)
    mu, Sigma = O.smooth_prior(rng, D, N, n_factors=5)
    noise = np.concatenate([np.full(3, 1e-5), np.full(7, 1e-5)])
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=rng.uniform(2.5, 3.5, K),
                              dt=DT, N=N)
    return demos


def timed(f, reps):
    ts = []
    out = None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    args = ap.parse_args(argv)
    reps = 1 if args.quick else 3
    demos = data()
    train, test = demos[:21], demos[21]
    print(f"problem: D={D} N={N} K={len(demos)} demos of {min(len(d) for d in demos)}-"
          f"{max(len(d) for d in demos)} steps, dt={DT}")

    # ---- EM fit, single phase, 100 iterations ------------------------------------------------
    t_fit, m = timed(lambda: ProMP(D, n_basis=N).fit(demos, DT, max_iter=100, tol=None), reps)
    print(f"EM fit, LinearPhase, 100 iterations: median {t_fit:.3f} s  (issue target <= 0.3 s)")
    t_conv, mc = timed(lambda: ProMP(D, n_basis=N).fit(demos, DT), reps)
    print(f"EM fit, LinearPhase, to convergence (tol 1e-7, {mc.n_iter_} iterations): median {t_conv:.3f} s")
    # literal vs fast on one reduced problem (2 demos cropped to 100 steps): Sigma_D is 1000 x 1000
    sub = [d[:100] for d in demos[:2]]
    m0 = ProMP(D, n_basis=N).fit(sub, DT, max_iter=0)
    t_lit, _ = timed(lambda: O.em_single(sub, DT, N, mu0=m0.mu_w_, Sigma0=m0.Sigma_w_, noise0=m0.noise_var_,
                                         kappa=1.0, target_var=m0.cov_prior_target_,
                                         noise_floor=np.full(D, 1e-12), n_iter=2), 1)
    t_fast_sub, _ = timed(lambda: ProMP(D, n_basis=N).fit(sub, DT, max_iter=2, tol=None), reps)
    print(f"  2 demos x 100 steps, 2 iterations: fast {t_fast_sub * 1e3:.1f} ms, literal oracle {t_lit:.2f} s, "
          f"fast/literal = {t_fast_sub / t_lit:.2e}")

    # ---- EM fit, two phase parameters -------------------------------------------------------
    ph = MultiPhase(2, 4.0)
    it_multi = 10
    t_multi, mm = timed(lambda: ProMP(D, n_basis=N, phase=ph).fit(demos, DT, max_iter=it_multi, tol=None, rng=0), 1)
    print(f"EM fit, MultiPhase(2), S={mm.n_phase_samples} samples, {it_multi} iterations: {t_multi:.2f} s "
          f"({t_multi / it_multi:.2f} s / iteration)  (issue target <= 5 s)")
    sub1 = [d[:100] for d in demos[:2]]
    t_mlit, (_, _, _, mu_a, _, _, _) = timed(lambda: O.em_multi_step(
        sub1, DT, N, 4.0, np.array([[1.0, 1.0], [0.9, 1.1]]), m0.mu_w_, m0.Sigma_w_, m0.noise_var_,
        kappa=1.0, target_var=m0.cov_prior_target_, noise_floor=np.full(D, 1e-12)), 1)
    t_mfast, _ = timed(lambda: ProMP(D, n_basis=N, phase=MultiPhase(2, 4.0), n_phase_samples=2,
                                     phase_proposal="prior").fit(sub1, DT, max_iter=1, tol=None, rng=0), reps)
    print(f"  2 demos x 100 steps, S=2, 1 iteration: fast {t_mfast * 1e3:.1f} ms, literal oracle {t_mlit:.2f} s, "
          f"fast/literal = {t_mfast / t_mlit:.2e}")

    # ---- online update + prediction of the robot DoFs ---------------------------------------
    m = ProMP(D, n_basis=N).fit(train, DT)
    Y = test[:200, :3]
    robot = list(range(3, 10))
    for S in (50, 15):
        ts = []
        for rep in range(reps):
            op = m.online(dims=[0, 1, 2], n_samples=S, rng=rep)
            for k in range(Y.shape[0]):
                t0 = time.perf_counter()
                op.update(Y[k])
                p = op.predict(horizon=400, out_dims=robot)
                ts.append(time.perf_counter() - t0)
        ts = np.array(ts).reshape(reps, -1)
        act = int(np.sum(p.weights >= 1e-12))
        print(f"online update + predict (robot mean and var, horizon 400, S={S}): median {np.median(ts) * 1e3:.2f} ms "
              f"over 200 steps (steps 1-20: {np.median(ts[:, :20]) * 1e3:.2f} ms, steps 181-200: "
              f"{np.median(ts[:, 180:]) * 1e3:.2f} ms; {act} samples above 1e-12 at the end)  "
              f"(issue target <= 0.5 ms)")
    # literal: recompute eq. (19)-(26) from all rows, S = 5, horizon 400, after 100 rows
    S5 = 5
    p5 = m.predict(Y[:100], DT, dims=[0, 1, 2], n_samples=S5, rng=0, horizon=400)
    a = p5.phase_samples[:, 0]
    zo = [O.z_linear(x, 100, DT) for x in a]
    zt = [O.z_linear(x, 400, DT) for x in a]
    t_plit, _ = timed(lambda: O.predict(m.mu_w_, m.Sigma_w_, m.noise_var_, N, zo, zt, Y[:100], (0, 1, 2)), 1)

    def fast5():
        return m.predict(Y[:100], DT, dims=[0, 1, 2], n_samples=S5, rng=0, horizon=400, out_dims=robot)
    t_pf, _ = timed(fast5, max(reps, 5))
    print(f"  batch predict after 100 rows, S={S5}, horizon 400: fast {t_pf * 1e3:.2f} ms, literal {t_plit:.2f} s, "
          f"fast/literal = {t_pf / t_plit:.2e}")


if __name__ == "__main__":
    main()
