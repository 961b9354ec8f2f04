"""Speed of the ProMP core on the calls that run: the policy's re-plan, a full prediction, the EM.

Usage:  python scripts/bench_promp.py [--quick] [--no-mp]

Every figure is a median measured in this one run, with numpy's default threading (whatever the
user's OpenBLAS does; nothing is set before numpy loads), printed beside

* its floor: the call's floating-point work counted from the matrix shapes, divided by this
  machine's dgemm rate measured here on one thread (a 400 x 400 product); for the EM the measured
  time of the exact posterior's LAPACK core alone (potrf + potri of the 22 per-demo precisions);
* movement_primitives (the ``bench`` extra: ``pip install -e .[bench]``) on the same work where it
  has the operation: ``ProMP.imitate`` (its EM) on the same demos resampled to its common time
  grid, and a per-phase-sample loop of ``condition_position`` via points giving the same full
  prediction (mean and variance of every DoF over 400 rows); skipped with ``--no-mp`` or when it
  is not installed (said so);
* the issue-16 target.

The EM's per-demo posteriors run on `handover_sim.promp._threads.per_item`'s threads (default 2
where the process may use two CPUs; the results are bit-identical): the EM rows are timed with the
default, and once with the plain loop (`set_threads(1)`).

The calls are the policy's (handover_sim/policy/phase.py, ``Continuous.update``):
``op.update(wrist)`` then ``op.predict(out_dims=robot, return_var=False, horizon=k + 2,
steps=[k, k + 1])`` at every control step, and a library user's ``ProMP.predict(rows, dt,
dims=wrist, n_samples=S, horizon=400)`` (mean and variance of all DoFs).

Problem (the handover's size): D = 10 (3 observed wrist DoFs + 7 robot joints), N = 20 basis
functions, 22 synthetic demos of 250-350 steps at dt = 0.01 s (tests/oracle_promp.py's sampler).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import oracle_promp as O  # noqa: E402

from handover_sim.promp import MultiPhase, ProMP  # noqa: E402
from handover_sim.promp._threads import get_threads, set_threads  # noqa: E402

D, N, DT = 10, 20, 0.01
WRIST, ROBOT = [0, 1, 2], list(range(3, 10))
MP_ITERS = 10


def data(seed=0, K=22):
    rng = np.random.default_rng(seed)
    mu, Sigma = O.smooth_prior(rng, D, N, n_factors=5)
    noise = np.full(D, 1e-5)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=rng.uniform(2.5, 3.5, K),
                              dt=DT, N=N)
    return demos


def med(f, reps):
    ts, out = [], None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t0)
    return float(np.median(ts)), out


def gemm_rate() -> float:
    """dgemm flops per second on one BLAS thread (400 x 400 x 400)."""
    from threadpoolctl import threadpool_limits
    a = np.random.default_rng(0).standard_normal((400, 400))
    with threadpool_limits(limits=1):
        t, _ = med(lambda: a @ a, 15)
    return 2 * 400 ** 3 / t


def row(name, t, unit, floor, target, mp=None, note=""):
    sc = 1e3 if unit == "ms" else 1.0
    s = f"  {name:<58s} {t * sc:9.3f} {unit}   floor {floor * sc:8.3f} {unit} (x{t / floor:6.1f})   target {target}"
    if mp is not None:
        s += f"   movement_primitives {mp * sc:9.3f} {unit} (ours x{mp / t:.0f} faster)"
    print(s + (f"   {note}" if note else ""), flush=True)


# ---- the policy's re-plan ----------------------------------------------------------------------
def replan_times(m, wrist, S, n_steps, reps):
    """Per-step time of update + predict as Continuous makes them (after its start; the calls are
    the same from the first step on)."""
    ts = []
    for rep in range(reps):
        op = m.online(dims=WRIST, n_samples=S, rng=rep)
        for k in range(n_steps):
            t0 = time.perf_counter()
            op.update(wrist[k])
            pred = op.predict(out_dims=ROBOT, return_var=False, horizon=k + 2, steps=[k, k + 1])
            _ = pred.mean[k + 1, 3:10], pred.z_mean[k + 1]
            ts.append(time.perf_counter() - t0)
    return float(np.median(ts))


def replan_flops(S, o=3, no=7):
    oN, UN = o * N, no * N
    upd = S * (2 * oN * o * N + 2 * o * N * o + 2 * oN * oN * o + 2 * o * o * oN)  # gains, Sv, C -= V^T V
    pred = S * (2 * oN * UN + 2 * 2 * N * no)  # mu_U = dm J^T, two rows
    return upd + pred


def full_predict_flops(S, Sa, T, m_rows=200, o=3):
    """Flops of a full prediction: the statistics and posteriors of all S samples, the moments of
    the Sa samples that carry weight (>= 1e-12) over the T rows where some active phase moves (the
    later rows are copies)."""
    oN, DN = o * N, D * N
    stats = S * (o * 2 * m_rows * N * N + 2 * m_rows * N * o)  # A, b
    post = S * (oN ** 3 / 3 + oN ** 3 + 2 * oN ** 2 * 2)  # chol, triangular inverse, products
    mean = Sa * 2 * oN * DN + Sa * T * 2 * N * D
    blocks = Sa * (2 * DN * oN * oN + D * 2 * N * oN * N)  # J C, (J C) J_d^T
    var = Sa * T * D * (2 * N * N + 2 * N)
    return stats + post + mean + blocks + var


# ---- movement_primitives -----------------------------------------------------------------------
def mp_module(disabled):
    if disabled:
        print("  (movement_primitives skipped: --no-mp)")
        return None
    try:
        import movement_primitives.promp as mpp
        return mpp
    except ImportError as e:
        print(f"  (movement_primitives not installed: {e}; pip install -e .[bench])")
        return None


def mp_prior(mpp, demos):
    """movement_primitives' ProMP learned on the demos resampled to a common grid (a few EM steps)."""
    L = min(d.shape[0] for d in demos)
    Ts = np.tile(np.linspace(0, 1, L), (len(demos), 1))
    Ys = np.array([d[np.round(np.linspace(0, d.shape[0] - 1, L)).astype(int)] for d in demos])
    p = mpp.ProMP(n_dims=D, n_weights_per_dim=N)
    p.imitate(Ts, Ys, n_iter=5)
    return p


def mp_full_predict(p, Y, alphas, T=400):
    """The same output by movement_primitives: per phase sample, condition on the observed rows as
    via points (condition_position, one call per row, the robot DoFs with a huge variance: only
    the wrist is observed), then mean and variance of every DoF over T rows; averaged over the
    samples (its ProMP has no phase posterior; the weighting is cheap and left out)."""
    cov = np.diag([1e-5] * 3 + [1e6] * (D - 3))
    means, vars_ = [], []
    for a in alphas:
        q = p
        for k in range(Y.shape[0]):
            y = np.concatenate([Y[k], np.zeros(D - 3)])
            q = q.condition_position(y, y_cov=cov, t=min(1.0, k * DT * a), t_max=1.0)
        t = np.clip(np.arange(T) * DT * a, 0, 1)
        means.append(q.mean_trajectory(t))
        vars_.append(q.var_trajectory(t))
    return np.mean(means, axis=0), np.mean(vars_, axis=0)


def mp_imitate(mpp, demos, n_iter):
    L = min(d.shape[0] for d in demos)
    Ts = np.tile(np.linspace(0, 1, L), (len(demos), 1))
    Ys = np.array([d[np.round(np.linspace(0, d.shape[0] - 1, L)).astype(int)] for d in demos])
    p = mpp.ProMP(n_dims=D, n_weights_per_dim=N)
    from threadpoolctl import threadpool_limits
    with threadpool_limits(limits=1):  # its best setting too (its E-step is small matrices as well)
        t0 = time.perf_counter()
        p.imitate(Ts, Ys, n_iter=n_iter, min_delta=0.0)
        return time.perf_counter() - t0


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--no-mp", action="store_true", help="skip movement_primitives")
    ap.add_argument("--no-em", action="store_true", help="skip the EM figures")
    ap.add_argument("--em-iters", type=int, default=100,
                    help="iterations timed for the '100 iterations' figures, scaled to 100 (each costs the same)")
    args = ap.parse_args(argv)
    reps = 1 if args.quick else 3
    from threadpoolctl import threadpool_info, threadpool_limits
    blas = ", ".join(f"{i['internal_api']} {i['num_threads']} threads" for i in threadpool_info()
                     if i.get("user_api") == "blas")
    load = os.getloadavg()
    rate = gemm_rate()
    demos = data()
    print(f"problem: D={D} N={N} K={len(demos)} demos of {min(len(d) for d in demos)}-"
          f"{max(len(d) for d in demos)} steps, dt={DT}; BLAS: {blas}; load {load[0]:.1f}; "
          f"dgemm {rate / 1e9:.1f} GFLOP/s (one thread)", flush=True)
    mpp = mp_module(args.no_mp)

    # ---- EM ----------------------------------------------------------------------------------
    if not args.no_em:
        em_section(args, demos, reps, mpp)
        calib_section(reps)
    infer_section(args, demos, reps, mpp, rate)


def em_section(args, demos, reps, mpp):
    from threadpoolctl import threadpool_limits
    print("EM (fit with calibrate=False: the EM alone; default threading unless said)")
    t_conv, mc = med(lambda: ProMP(D, n_basis=N).fit(demos, DT, calibrate=False), reps)
    it = args.em_iters
    t100, _ = med(lambda: ProMP(D, n_basis=N).fit(demos, DT, max_iter=it, tol=None, calibrate=False), reps)
    with threadpool_limits(limits=1):
        t100_1, _ = med(lambda: ProMP(D, n_basis=N).fit(demos, DT, max_iter=it, tol=None, calibrate=False), reps)
    threads = get_threads()
    set_threads(1)
    try:
        t100_p1, _ = med(lambda: ProMP(D, n_basis=N).fit(demos, DT, max_iter=it, tol=None, calibrate=False), reps)
    finally:
        set_threads(threads)
    t100, t100_1, t100_p1 = t100 * 100 / it, t100_1 * 100 / it, t100_p1 * 100 / it
    # floor: the exact posterior's LAPACK core, 22 x (potrf + potri) on the 200 x 200 precisions
    import scipy.linalg.lapack as lapack
    Ps = [np.cov(np.random.default_rng(i).standard_normal((D * N, 3 * D * N))) for i in range(len(demos))]

    def core():
        for P in Ps:
            c, _ = lapack.dpotrf(P, lower=1, clean=1)
            lapack.dpotri(c, lower=1)
    with threadpool_limits(limits=1):
        t_core, _ = med(core, 7)
    mp100 = None
    if mpp is not None:
        # its iterations cost the same each (fixed-size E and M steps): MP_ITERS timed, scaled to 100
        mp100 = mp_imitate(mpp, demos, MP_ITERS) * 100 / MP_ITERS
    row(f"EM to convergence (tol 1e-7, {mc.n_iter_} iterations)", t_conv, "s", t_core * (mc.n_iter_ + 1),
        "<= 0.3 s")
    sc = "" if it == 100 else f" ({it} timed, x{100 / it:g})"
    row("EM, 100 iterations (tol=None)" + sc, t100, "s", t_core * 101, "<= 1.5 s, >= 8x m_p", mp=mp100,
        note=f"(m_p imitate on the demos resampled to a common grid, {MP_ITERS} iterations timed on one BLAS thread, x{100 // MP_ITERS})"
        if mp100 else "")
    row("EM, 100 iterations, one BLAS thread" + sc, t100_1, "s", t_core * 101, "")
    row("EM, 100 iterations, the plain loop (set_threads(1))" + sc, t100_p1, "s", t_core * 101, "",
        note=f"(default: {threads} per-demo thread(s); the floor is one thread's)")
    ph = MultiPhase(2, 4.0)
    t_multi, mm = med(lambda: ProMP(D, n_basis=N, phase=ph).fit(demos, DT, calibrate=False, rng=0), reps)
    row(f"MultiPhase(2) EM to convergence (S={mm.n_phase_samples}, {mm.n_iter_} iterations)", t_multi, "s",
        t_core * mm.n_phase_samples * (mm.n_iter_ + 1), "<= 5 s",
        note="(floor: the LAPACK core per demo and sample)")



def calib_section(reps):
    """The default fit, which calibrates the observation model of inference, beside the EM alone,
    on the calibration's own problem (`scripts/calib_proxy.py`'s seed-0 training set: 2 DoFs, 20
    demos of 400-1000 steps with 180-step gaps); the issue-17 budget is the fit plus 5x."""
    import warnings

    import calib_proxy as cp

    train, _ = cp.dataset(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        t_em, _ = med(lambda: ProMP(2, n_basis=20).fit(train, cp.DT, calibrate=False), reps)
        t_cal, m = med(lambda: ProMP(2, n_basis=20).fit(train, cp.DT), reps)
    print("calibrated fit (scripts/calib_proxy.py seed 0: 2 DoFs, 20 demos with 180-step gaps; the floor "
          "column is fit(calibrate=False))")
    row(f"fit() with the defaults ({m.calibration_['n_evals']} score evaluations)", t_cal, "s", t_em,
        "<= 6x fit(calibrate=False) (issue 17: the fit plus 5x)",
        note=f"(of which the searches {m.calibration_['seconds']:.3f} s)")


def infer_section(args, demos, reps, mpp, rate):
    # ---- the policy's re-plan and the full prediction -----------------------------------------
    # as the policy's interaction model (policy/model.py): given noise and prior strength
    m = ProMP(D, n_basis=N, cov_prior=1e-3, noise_var=np.full(D, 9e-6)).fit(demos[:21], DT)
    test = demos[21]
    n_steps = min(test.shape[0], 300)
    print(f"inference (model fit on demos 0-20 with noise_var and cov_prior given, as the policy's; "
          f"replaying demo 21, {n_steps} steps)")
    for S in (20, 50):
        t = replan_times(m, test[:, :3], S, n_steps, reps)
        row(f"re-plan (policy's call), S={S}", t, "ms", replan_flops(S) / rate,
            "<= 0.1 ms" if S == 20 else "<= 0.2 ms")
    Y = test[:200, :3]
    for S in (20, 50):
        t, p = med(lambda: m.predict(Y, DT, dims=WRIST, n_samples=S, rng=0, horizon=400), max(reps, 5))
        op = m.online(dims=WRIST, n_samples=S, rng=0, observed=Y)
        tp, _ = med(lambda: op.predict(horizon=400), max(reps, 5))
        mpt = None
        if mpp is not None and S == 50:
            S_mp = 2 if args.quick else 5
            pm = mp_prior(mpp, demos[:21])
            t_mp, _ = med(lambda: mp_full_predict(pm, Y, p.phase_samples[:S_mp, 0]), 1)
            mpt = t_mp * S / S_mp
        Sa = int(np.sum(p.weights >= 1e-12))
        Te = int(np.argmax(p.z_mean == p.z_mean[-1])) + 1
        fl = full_predict_flops(S, Sa, Te)
        row(f"full predict(), 200 rows observed, 400 out, S={S} ({Sa} active, {Te} rows move)", t, "ms",
            fl / rate,
            "<= 3 ms" if S == 50 else "", mp=mpt,
            note=f"(m_p: {S_mp} samples timed, scaled to {S})" if mpt else "")
        row(f"  of which OnlinePredictor.predict(horizon=400), S={S}", tp, "ms",
            (fl - S * 3 * (2 * 200 * N * N + 2 * 200 * N) - S * (60 ** 3 / 3 + 60 ** 3 + 4 * 60 ** 2)) / rate, "")


if __name__ == "__main__":
    main()
