"""The core's thread pool: does LAPACK release the GIL, and from what size do two threads pay (EM, calibration)?

Usage:  python scripts/bench_threads.py [--reps 3] [--busy] [--calibration 2 4 7]

The measurements, each printed with the ratio it gives, every figure a median of ``--reps``
(1 and 2 by default, 1-3 with ``--busy``, 4 alone with ``--calibration``):

1. The GIL. Two Python threads each factorise and invert (dpotrf + dpotri) the same 8 matrices of
   320 rows, against one thread doing it once: the work rate of two threads over one's, through
   scipy's f2py wrappers (``scipy.linalg.lapack``) and through the routines' pointers that the EM
   calls (`handover_sim.promp._lapack`). About 1 means the threads took turns.
2. The EM, 20 synthetic demos (tests/oracle_promp.py's sampler), 30 iterations, at D N = 40 ... 320
   weights: one per-demo thread against two (`set_threads`), the size rule `_threads.MIN_ROWS`
   lifted so that both settings really run as asked. Where two are slower, the hand-offs between
   threads cost more than the factorisations they share.
3. With ``--busy``: the same EM at D N = 200 while another process spins on one core.
4. With ``--calibration D [D ...]``: a calibrated fit (every default) of the synthetic proxy of
   ``scripts/calib_proxy.py`` (seed 0, ``--dofs D``), its held-out posteriors' chunks
   (`heldout.posteriors`) on one thread against two (`heldout.MIN_PARALLEL_ROWS` lifted), wall and CPU
   time, and whether the two fits are equal (the calibration record but its timings, and the moments
   of inference).

One BLAS thread throughout (as the core runs). The machine is shared: compare within a run.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import sys
import threading
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import oracle_promp as O  # noqa: E402
from bench_promp import med  # noqa: E402  (this folder is on sys.path when run as a script)

from handover_sim.promp import ProMP, learn  # noqa: E402
from handover_sim.promp._threads import get_threads, set_threads  # noqa: E402


def gil(reps):
    from scipy.linalg import lapack

    from handover_sim.promp import _lapack

    rng = np.random.default_rng(0)
    X = rng.standard_normal((8, 320, 400))
    Ps = X @ np.swapaxes(X, 1, 2) / 400

    def f2py():
        for P in Ps:
            c, _ = lapack.dpotrf(P, lower=1, clean=1)
            lapack.dpotri(c, lower=1)

    def pointers():
        a = np.swapaxes(Ps, 1, 2).copy()  # column-major storage, a fresh copy each time
        _lapack.potrf_lower(a)
        _lapack.potri_lower(a)

    def two(f):
        ts = [threading.Thread(target=f) for _ in range(2)]
        for t in ts:
            t.start()
        for t in ts:
            t.join()

    print("1. two threads each running dpotrf + dpotri on 8 matrices of 320 rows, against one thread")
    for name, f in (("f2py wrappers", f2py), ("pointers (the EM's)", pointers)):
        f()
        t1, _ = med(f, reps)
        t2, _ = med(lambda: two(f), reps)
        print(f"   {name:<22s} one thread {t1 * 1e3:7.1f} ms, two doing twice the work {t2 * 1e3:7.1f} ms: "
              f"work rate x{2 * t1 / t2:.2f}", flush=True)


def _demos(D, N, K=20, seed=0):
    rng = np.random.default_rng(seed)
    mu, Sigma = O.smooth_prior(rng, D, N, n_factors=3)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=np.full(D, 1e-5),
                              durations=rng.uniform(2.5, 3.5, K), dt=0.01, N=N)
    return demos


def _em(demos, D, N):
    ProMP(D, n_basis=N).fit(demos, 0.01, calibrate=False, max_iter=30, tol=None)


def em_sizes(reps, sizes):
    print("2. EM, 20 demos, 30 iterations: two per-demo threads against one (MIN_ROWS lifted)")
    old_rule, old_n = learn.MIN_ROWS, get_threads()
    learn.MIN_ROWS = 0
    try:
        for D, N in sizes:
            demos = _demos(D, N)
            t = {1: [], 2: []}
            for _ in range(reps):  # alternating
                for n in (1, 2):
                    set_threads(n)
                    t0 = time.perf_counter()
                    _em(demos, D, N)
                    t[n].append(time.perf_counter() - t0)
            t1, t2 = float(np.median(t[1])), float(np.median(t[2]))
            print(f"   D N = {D * N:3d}: one thread {t1:6.3f} s, two {t2:6.3f} s: two are x{t1 / t2:.2f} as fast",
                  flush=True)
    finally:
        learn.MIN_ROWS = old_rule
        set_threads(old_n)
    print(f"   (the default uses two threads from D N = {learn.MIN_ROWS} on)")


def _spin(seconds):
    t0 = time.time()
    while time.time() - t0 < seconds:
        pass


def busy(reps):
    print("3. the same EM at D N = 200 with another process spinning on one core")
    D, N = 10, 20
    demos = _demos(D, N)
    proc = mp.get_context("spawn").Process(target=_spin, args=(600,), daemon=True)
    proc.start()
    old = get_threads()
    try:
        time.sleep(0.5)
        t = {1: [], 2: []}
        for _ in range(reps):
            for n in (1, 2):
                set_threads(n)
                t0 = time.perf_counter()
                _em(demos, D, N)
                t[n].append(time.perf_counter() - t0)
    finally:
        proc.terminate()
        set_threads(old)
    t1, t2 = float(np.median(t[1])), float(np.median(t[2]))
    print(f"   one thread {t1:6.3f} s, two {t2:6.3f} s: two are x{t1 / t2:.2f} as fast", flush=True)


def calibration(reps, dofs):
    import warnings

    from calib_proxy import DT, dataset  # noqa: E402  (this folder is on sys.path when run as a script)

    from handover_sim.promp import heldout

    print("4. a calibrated fit of the proxy (seed 0): the held-out posteriors on one thread against two "
          "(MIN_PARALLEL_ROWS lifted)")
    old_rule, old_n = heldout.MIN_PARALLEL_ROWS, get_threads()
    heldout.MIN_PARALLEL_ROWS = 0
    try:
        for D in dofs:
            train, _ = dataset(0, dofs=D)
            t = {1: [], 2: []}
            fits = {}
            for _ in range(reps):  # alternating
                for n in (1, 2):
                    set_threads(n)
                    with warnings.catch_warnings():
                        warnings.simplefilter("ignore")
                        w0, c0 = time.perf_counter(), time.process_time()
                        fits[n] = ProMP(D, n_basis=20).fit(train, DT)
                        t[n].append((time.perf_counter() - w0, time.process_time() - c0))
            (w1, c1), (w2, c2) = (np.median(np.array(t[n]), axis=0) for n in (1, 2))

            def record(m):
                def strip(x):
                    if isinstance(x, dict):
                        return {k: strip(v) for k, v in x.items() if k != "seconds"}
                    return [strip(v) for v in x] if isinstance(x, list) else x
                return strip(m.calibration_), [np.asarray(getattr(m, a)).tobytes() for a in
                                               ("predict_noise_var_", "Sigma_w_predict_", "mu_w_predict_")]

            same = record(fits[1]) == record(fits[2])
            print(f"   D = {D} (bordered precisions of {20 * D + 1} rows): one thread {w1:6.2f} s wall, "
                  f"{c1:6.2f} s CPU; "
                  f"two {w2:6.2f} s wall, {c2:6.2f} s CPU: x{w1 / w2:.2f} the wall rate, x{c2 / c1:.2f} the CPU; "
                  f"equal fits: {same}", flush=True)
    finally:
        heldout.MIN_PARALLEL_ROWS = old_rule
        set_threads(old_n)
    print(f"   (the default uses two threads from {heldout.MIN_PARALLEL_ROWS} rows on)")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=3, help="repetitions per figure (median)")
    ap.add_argument("--busy", action="store_true", help="also time the EM beside a process spinning on a core")
    ap.add_argument("--calibration", type=int, nargs="+", default=[], metavar="D",
                    help="only the calibration's threads, on the proxy with these DoF counts")
    args = ap.parse_args(argv)
    from threadpoolctl import threadpool_limits

    print(f"load {os.getloadavg()[0]:.1f}; default per-demo threads here: {get_threads()}", flush=True)
    with threadpool_limits(limits=1):
        if args.calibration:
            calibration(args.reps, args.calibration)
            return 0
        gil(args.reps)
        em_sizes(args.reps, [(2, 20), (5, 20), (8, 20), (10, 20), (16, 20)])
        if args.busy:
            busy(args.reps)
    return 0


if __name__ == "__main__":
    sys.exit(main())
