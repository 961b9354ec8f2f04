"""Speed of the ProMP core at the handover's problem size, fast path vs the literal oracle.

Usage:  python scripts/bench_promp.py [--quick] [--demos PATH] [--hot-only]

``--demos PATH`` (a DemoSet .npz) runs the closed-loop hot-call benchmark on real handover demos
(fit on demos 1.., replay demo 0) instead of the synthetic ones; ``--hot-only`` skips the EM and
batch sections. The hot call is the one the online policy makes at every 10 ms control step:
``op.update(wrist); op.predict(via=[(t_now, robot, q_now, 1e-6)], out_dims=robot, return_var=False)``;
its "before" figure is the online predictor of git revision 8e7b916 (loaded with ``git show``,
skipped if git or the revision is unavailable), run on the same model, samples and rows.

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
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
import types  # noqa: E402

import numpy as np  # noqa: E402

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
import oracle_promp as O  # noqa: E402

from handover_sim.promp import MultiPhase, ProMP  # noqa: E402

D, N, DT = 10, 20, 0.01
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OLD_REV = "8e7b916"  # the online predictor before the hot-call work (sequential scalar updates)
ROBOT = list(range(3, 10))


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


def old_online_class():
    """OnlinePredictor of git revision OLD_REV, or None if it cannot be loaded."""
    try:
        src = subprocess.run(["git", "-C", ROOT, "show", f"{OLD_REV}:handover_sim/promp/infer.py"],
                             capture_output=True, text=True, check=True, timeout=30).stdout
        mod = types.ModuleType("_infer_old")
        sys.modules[mod.__name__] = mod  # dataclasses look their module up
        exec(compile(src, f"{OLD_REV}:infer.py", "exec"), mod.__dict__)
        return mod.OnlinePredictor
    except (OSError, subprocess.SubprocessError, SyntaxError, AttributeError, ImportError, TypeError) as e:
        print(f"  (old code of {OLD_REV} not available: {type(e).__name__}: {e})")
        return None


def hot_call(m, wrist, q, S, n_steps, reps, *, cls=None, return_var=False, steps=False, via=True):
    """Median / 90th-percentile / mean time (ms) of update + predict, one closed-loop replay per rep."""
    ts = []
    for rep in range(reps):
        op = m.online(dims=[0, 1, 2], n_samples=S, rng=rep)
        if cls is not None:
            op = cls(m, op.dims, op.alphas, op.dt)
        for k in range(n_steps):
            kw = {"steps": [k, k + 1]} if steps else {}
            t0 = time.perf_counter()
            op.update(wrist[k])
            if via:
                kw["via"] = [(k * DT, ROBOT, q[k], 1e-6)]
            pred = op.predict(out_dims=ROBOT, return_var=return_var, **kw)
            _ = pred.mean[k + 1, 3:10], pred.z_mean[k]
            ts.append(time.perf_counter() - t0)
    ts = np.array(ts) * 1e3
    return float(np.median(ts)), float(np.percentile(ts, 90)), float(np.mean(ts))


def hot_section(m, test, reps, label):
    n_steps = min(test.shape[0] - 2, 300)
    wrist, q = test[:, :3], test[:, 3:10]
    old = old_online_class()
    print(f"hot call, {label}: update(wrist) + predict(via=[(t, robot, q, 1e-6)], out_dims=robot), "
          f"median over {n_steps} steps x {reps} replays (p90, mean in brackets)  (issue target <= 0.5 ms)")
    for S in (50, 15):
        new = hot_call(m, wrist, q, S, n_steps, reps)
        line = f"  S={S}, return_var=False: {new[0]:.3f} ms ({new[1]:.3f}, {new[2]:.3f})"
        if old is not None:
            o = hot_call(m, wrist, q, S, n_steps, reps, cls=old)
            line += f"   old code ({OLD_REV}): {o[0]:.3f} ms ({o[1]:.3f}, {o[2]:.3f}), x{o[0] / new[0]:.1f}"
        print(line)
        st = hot_call(m, wrist, q, S, n_steps, reps, steps=True)
        print(f"  S={S}, return_var=False, steps=[k, k+1]: {st[0]:.3f} ms ({st[1]:.3f}, {st[2]:.3f})")
        nv = hot_call(m, wrist, q, S, n_steps, reps, via=False)
        line = f"  S={S}, return_var=False, no via: {nv[0]:.3f} ms ({nv[1]:.3f}, {nv[2]:.3f})"
        if old is not None:
            o = hot_call(m, wrist, q, S, n_steps, reps, cls=old, via=False)
            line += f"   old code: {o[0]:.3f} ms ({o[1]:.3f}, {o[2]:.3f}), x{o[0] / nv[0]:.1f}"
        print(line)
        v = hot_call(m, wrist, q, S, n_steps, reps, return_var=True)
        line = f"  S={S}, return_var=True: {v[0]:.3f} ms ({v[1]:.3f}, {v[2]:.3f})"
        if old is not None:
            o = hot_call(m, wrist, q, S, n_steps, reps, cls=old, return_var=True)
            line += f"   old code: {o[0]:.3f} ms ({o[1]:.3f}, {o[2]:.3f}), x{o[0] / v[0]:.1f}"
        print(line)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer repetitions")
    ap.add_argument("--demos", default=None, help="DemoSet .npz for the hot-call benchmark (real demos)")
    ap.add_argument("--hot-only", action="store_true", help="only the closed-loop hot-call benchmark")
    args = ap.parse_args(argv)
    reps = 1 if args.quick else 3
    if args.demos is not None:
        from handover_sim.demos import DemoSet
        tr = [d.trajectory() for d in DemoSet.load(args.demos)]
        mr = ProMP(D, cov_prior=1e-3, noise_var=np.full(D, 9e-6)).fit(tr[1:], DT)
        print(f"problem: {len(tr)} demos from {args.demos}, {min(len(t) for t in tr)}-"
              f"{max(len(t) for t in tr)} steps; fit on demos 1.. ({mr.n_iter_} EM iterations)")
        hot_section(mr, tr[0], reps, f"real demos, replaying demo 0 ({tr[0].shape[0]} rows)")
    demos = data()
    if args.hot_only:
        if args.demos is None:
            m = ProMP(D, n_basis=N).fit(demos[:21], DT)
            hot_section(m, demos[21], reps, "synthetic demos, replaying demo 21")
        return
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
    if args.demos is None:
        hot_section(m, test, reps, "synthetic demos, replaying demo 21")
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
