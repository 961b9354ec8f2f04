"""Synthetic proxy for held-out recorded 2-D movements: does the calibrated observation model hold?

Movements come from a generator unrelated to the ProMP: handwriting-like 2-D strokes (a base letter
of three Fourier harmonics per seed), per movement the writer's size, slant and place (a global
affine map), small local shape perturbations of the harmonics, detail outside the basis' span
(harmonics 5-9 over the movement, finer than 20 basis functions resolve), smooth within-movement
speed variations (a monotone time warp, +-4 %), durations 4-10 s at dt = 0.01 s and 1e-3 sensor
noise (``--variant`` widens the speed variation, the shape variation or the detail; `VARIANTS`).
20 training demos, each with a 180-step gap of NaNs at a
random place; 20 test movements, the first 50 % observed, the rest predicted with
``ProMP(2, n_basis=20).fit(train, dt)`` and ``predict(observed, dt, n_samples=50)``.

Prints, per seed and condition: median relative alpha error, RMSE of the unobserved half, coverage
of the unobserved entries by mean +- 2 std, and the fit / calibration times of that run.

    python scripts/calib_proxy.py --seeds 0 1 2 3 4
    python scripts/calib_proxy.py --quick --dofs 7 --climb --seeds 0   # 7-DoF movements, the cost there
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from handover_sim.promp import ProMP
from handover_sim.promp._threads import set_threads

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calib_lasa import loo_select, score, summary  # noqa: E402  (the same per-movement scores as on LASA)

DT = 0.01
# generator variants (``--variant``): how far the movements depart from what a ProMP with a linear
# phase spans. "base" is the generator above; the others widen one departure (or all three) to
# check that the calibrated defaults are not tuned to one generator's figures.
VARIANTS = {
    "base": {"warp": 0.04, "shape": 0.03, "detail": 0.01},
    "warp": {"warp": 0.15, "shape": 0.03, "detail": 0.01},  # within-movement speed +-15 %
    "shape": {"warp": 0.04, "shape": 0.10, "detail": 0.01},  # local shape variation 10 %
    "detail": {"warp": 0.04, "shape": 0.03, "detail": 0.03},  # out-of-span detail 3x
    "hard": {"warp": 0.15, "shape": 0.10, "detail": 0.03},
}


def make_letter(rng):
    """Base stroke: Fourier coefficients (2, 3) of x(u), y(u), u in [0, 1], each DoF std 0.5."""
    k = np.arange(1, 4)
    amp = rng.normal(0, 1, (2, 3)) / k
    amp *= 0.5 / np.sqrt(0.5 * np.sum(amp ** 2, axis=1, keepdims=True))
    ph = rng.uniform(0, 2 * np.pi, (2, 3))
    return amp, ph


def movement(rng, letter, T, *, warp, shape, detail, extra=()):  # the departures: a VARIANTS entry
    """One movement (T, 2) of ``letter``; with ``extra`` letters, (T, 2 + 2 len(extra)): each
    further pair of DoFs another letter, written with the same time warp (one movement of a
    many-DoF system), its own shape variation, affine map and detail drawn after the first pair's."""
    t = np.linspace(0.0, 1.0, T)
    # smooth speed variation: u(t) = t + sum_j c_j sin(pi j t) / (pi j), j = 2..4, |du/dt - 1| <= warp
    c = rng.uniform(-1, 1, 3)
    c *= warp / max(np.sum(np.abs(c)), 1e-9)
    u = t + sum(c[i] * np.sin(np.pi * j * t) / (np.pi * j) for i, j in enumerate((2, 3, 4)))
    Y = np.concatenate([_written(rng, lt, u, shape, detail) for lt in (letter,) + tuple(extra)], axis=1)
    return Y + 1e-3 * rng.standard_normal(Y.shape)


def _written(rng, letter, u, shape, detail):
    """The two DoFs of ``letter`` along the warped time u, without the sensor noise."""
    amp, ph = letter
    k = np.arange(1, 4)
    a = amp * (1 + shape * rng.standard_normal(amp.shape))  # local shape variation
    p = ph + shape * rng.standard_normal(ph.shape)
    Y = np.einsum("dk,tdk->td", a, np.sin(2 * np.pi * k[None, None, :] * u[:, None, None] + p[None]))
    # the writer's size, slant and place: a global affine map (scale 8 %, shear 0.1, offset 0.1)
    M = np.eye(2) * (1 + 0.08 * rng.standard_normal()) + np.array([[0, 0.1], [0, 0]]) * rng.standard_normal()
    Y = Y @ M.T + 0.1 * rng.standard_normal(2)
    # out-of-span detail: two harmonics 5-9 per DoF, finer than 20 basis functions of width
    # 1/19 resolve (their response falls below 1/e above ~3 cycles per movement)
    for d in range(2):
        for kh in rng.integers(5, 10, 2):
            Y[:, d] += detail * np.sin(2 * np.pi * kh * u + rng.uniform(0, 2 * np.pi))
    return Y


def dataset(seed, variant="base", steps=(400, 1000), gaps=True, dofs=2):
    """20 training demos with a 180-step gap each and 20 test movements, of steps[0]..steps[1] rows
    (``gaps=False``: the same demos without their gaps). ``dofs`` > 2: the first ``dofs`` DoFs of
    movements of ceil(dofs / 2) letters written together (`movement`); the letters past the first
    and their draws come after all of dofs = 2's, so its first two DoFs differ from dofs = 2's."""
    if variant not in VARIANTS:
        raise ValueError(f"proxy variant must be one of {sorted(VARIANTS)}, got {variant!r}")
    lo, hi = steps
    if not 182 <= lo <= hi:
        raise ValueError(f"steps must be LO <= HI with LO >= 182 (a 180-step gap leaves 2 rows), got {steps}")
    if not (isinstance(dofs, int) and dofs >= 2):
        raise ValueError(f"dofs must be an int >= 2, got {dofs!r}")
    kw = VARIANTS[variant]
    rng = np.random.default_rng(seed)
    letter = make_letter(rng)
    extra = tuple(make_letter(rng) for _ in range((dofs - 1) // 2))
    train, test = [], []
    for _ in range(20):
        T = int(rng.integers(lo, hi + 1))
        Y = movement(rng, letter, T, **kw, extra=extra)[:, :dofs]
        g = int(rng.integers(0, T - 180))  # drawn either way: the same movements with or without gaps
        if gaps:
            Y[g:g + 180] = np.nan
        train.append(Y)
    for _ in range(20):
        test.append(movement(rng, letter, int(rng.integers(lo, hi + 1)), **kw, extra=extra)[:, :dofs])
    return train, test


# ``--hand-grid``: fixed noise_var x cov_prior chosen in hindsight on the test movements themselves
# (an optimistic reference, not a method: what the best constants of the core's family reach). Wider in
# cov_prior than calib_lasa's HAND_KAPPA: the calibration chooses kappa 3e-7..0.1 on this proxy.
HAND_NOISE = tuple(float(x) for x in 10.0 ** np.arange(-5.0, -1.9, 0.5))
HAND_KAPPA = (1e-3, 1e-2, 1e-1, 1.0, 10.0)


def hand_grid(train, test):
    """Per cell of HAND_NOISE x HAND_KAPPA: `evaluate` of ProMP(noise_var, cov_prior).fit(train), predicted
    with the calibrated default's phase design (an evenly spaced grid of 50 phases)."""
    out = {}
    for nv in HAND_NOISE:
        for k in HAND_KAPPA:
            mk = ProMP(2, n_basis=20, noise_var=[nv, nv], cov_prior=k).fit(train, DT)
            out[(nv, k)] = evaluate(mk, test, sampling="grid")
    return out


def evaluate(model, test, **kw):
    """(median alpha error, RMSE, +-2 sigma coverage) of the unobserved halves of ``test``."""
    return summary([score(model, Y, 0.5, DT, **kw) for Y in test])


def _refit_choice(rec):
    """The default's refit multiple (calibrate_refit="search") and the held-out scores behind it."""
    rs = rec.get("refit_search")
    if not rs:
        return "none (not searched)"
    return (f"{rs['chosen']:g}x of {rs['multiples']} (held-out {rs['criterion']} criterion on {rs['evidence']} "
            f"evidence {', '.join(f'{v:.3f}' for v in rs['score'])})")


def _fmt(a):
    return "[" + " ".join(f"{x:.3g}" for x in a) + "]"


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--variant", default="base", choices=sorted(VARIANTS),
                    help="the generator: base (the default) or one with a wider departure from the ProMP's span")
    ap.add_argument("--quick", action="store_true", help="defaults and calibrate=False only")
    ap.add_argument("--criteria", nargs="+", default=[], choices=["log", "mean", "split"],
                    help="also fit with these calibrate_criterion values (the default is 'split'; 'mean' "
                         "is the handover's) and evaluate them")
    ap.add_argument("--criterion-mean", action="store_true", help="the same as --criteria mean")
    ap.add_argument("--refine", type=int, default=0,
                    help="also fit with calibrate_refine=R and predict with refine=R (the calibration "
                         "integrates the phase as the prediction does)")
    ap.add_argument("--grid", type=int, nargs="+", default=[],
                    help="also fit with calibrate_grid=G (phase grid points per held-out demo; the default is 50) "
                         "and evaluate it")
    ap.add_argument("--loo-select", action="store_true",
                    help="also the reference method of scripts/calib_lasa.py --loo-select (fixed noise_var x "
                         "cov_prior chosen by exact leave-one-out; 320 extra fits per seed)")
    ap.add_argument("--steps", type=int, nargs=2, default=[400, 1000], metavar=("LO", "HI"),
                    help="rows per movement (default 400 1000, 4-10 s); shorter movements make the 180-step gaps "
                         "overlap more (the failure mode calibrate_spread contains)")
    ap.add_argument("--spread-warn", action="store_true",
                    help="also fit with calibrate_spread='warn' (the calibration's choice kept under a wide prior)")
    ap.add_argument("--hand-grid", action="store_true",
                    help="also the best fixed noise_var x cov_prior of HAND_NOISE x HAND_KAPPA chosen in hindsight "
                         "on the test movements, by RMSE and by alpha error (35 extra fits per seed)")
    ap.add_argument("--refit-multiples", type=float, nargs="+", default=[], metavar="C",
                    help="also, per multiple C, the fit with noise_var fixed at C x the calibrated noise (the EM "
                         "refitted there, kappa calibrated): its held-out criterion (the calibration record's "
                         "score) and the test figures, inferred at C x the noise and at the calibrated noise")
    ap.add_argument("--refit-calibrated", action="store_true",
                    help="also fit with calibrate_refit='calibrated' (the default before: the weights refitted at "
                         "the calibrated noise itself, not at the multiple of it that the default's search chooses)")
    ap.add_argument("--climb", action="store_true",
                    help="also the cheaper searches: calibrate_search='climb' (decade steps while the held-out "
                         "score rises, instead of every decade) and climb with calibrate_refit='calibrated'; "
                         "each with its fit CPU time and its ratio to fit(calibrate=False)")
    ap.add_argument("--max-folds", type=int, nargs="+", default=[], metavar="M",
                    help="also fit with calibrate_max_folds=M (M of the 20 training demos held out, evenly spaced, "
                         "instead of all 20: a cheaper calibration), each with its evaluations and fit CPU time")
    ap.add_argument("--no-gaps", action="store_true",
                    help="the training demos without their 180-step gaps (the same movements)")
    ap.add_argument("--dofs", type=int, default=2,
                    help="DoFs of the movements (default 2; more: several letters written together, `dataset`)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time each fit this many times (alternating) and report the least CPU time")
    args = ap.parse_args(argv)
    if any(m < 3 for m in args.max_folds):
        sys.exit(f"--max-folds must be >= 3 (the calibration's least number of held-out demos), got {args.max_folds}")
    if any(not (np.isfinite(c) and c > 0) for c in args.refit_multiples):
        sys.exit(f"--refit-multiples must be finite and > 0, got {args.refit_multiples}")
    # the fits' CPU times are the plain loop's: the core's threads (`promp._threads`, two where two
    # CPUs may run the process) add CPU for wall time (scripts/bench_threads.py measures them)
    set_threads(1)
    D = args.dofs
    if (args.loo_select or args.hand_grid) and D != 2:
        sys.exit("--loo-select and --hand-grid fit 2-DoF models only (use --dofs 2)")
    extra = list(dict.fromkeys(args.criteria + (["mean"] if args.criterion_mean else [])))
    print("seed | condition | median alpha error | RMSE unobserved half | +-2 sigma coverage")
    per_condition: dict = {}  # condition (without its per-seed details in parentheses) -> [(ae, rmse, cv)]
    for seed in args.seeds:
        try:
            train, test = dataset(seed, args.variant, tuple(args.steps), gaps=not args.no_gaps, dofs=args.dofs)
        except ValueError as e:
            sys.exit(str(e))
        t_fit = c_fit = t_cal = c_cal = float("inf")
        for _ in range(max(1, args.repeat)):  # the least of repeated timings: the machine is shared
            t0, c0 = time.perf_counter(), time.process_time()
            m0 = ProMP(D, n_basis=20).fit(train, DT, calibrate=False)
            t_fit, c_fit = min(t_fit, time.perf_counter() - t0), min(c_fit, time.process_time() - c0)
            with warnings.catch_warnings(record=True) as wl:
                warnings.simplefilter("always")
                t0, c0 = time.perf_counter(), time.process_time()
                m = ProMP(D, n_basis=20).fit(train, DT)
                t_cal, c_cal = min(t_cal, time.perf_counter() - t0), min(c_cal, time.process_time() - c0)
        c = m.calibration_
        conds = [
            ("defaults (calibrated)", m, {}),
            ("defaults, refine=2", m, {"refine": 2}),
            ("uncalibrated (calibrate=False)", m0, {}),
            ("uncalibrated, noise_var=1e-4 by hand", ProMP(D, n_basis=20, noise_var=[1e-4] * D).fit(
                train, DT, calibrate=False), {}),
            ("uncalibrated, noise 1e-4, refine=4", None, {"refine": 4}),
        ]
        todo = [conds[0], conds[2]] if args.quick else conds
        others = {}
        for crit in extra:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                others[crit] = ProMP(D, n_basis=20).fit(train, DT, calibrate_criterion=crit)
            todo = todo + [(f"calibrate_criterion='{crit}'", others[crit], {})]
        if args.spread_warn:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mw = ProMP(D, n_basis=20).fit(train, DT, calibrate_spread="warn")
            todo = todo + [("calibrate_spread='warn'", mw, {})]
        for g in args.grid:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                mg = ProMP(D, n_basis=20).fit(train, DT, calibrate_grid=g)
            todo = todo + [(f"calibrate_grid={g}", mg, {})]
        if args.refine > 0:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c0 = time.process_time()
                mr = ProMP(D, n_basis=20).fit(train, DT, calibrate_refine=args.refine)
                c_ref = time.process_time() - c0
            todo = todo + [(f"calibrate_refine={args.refine}, refine={args.refine} (fit CPU {c_ref:.2f} s)", mr,
                            {"refine": args.refine})]
        if args.refit_calibrated:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c0 = time.process_time()
                mc = ProMP(D, n_basis=20).fit(train, DT, calibrate_refit="calibrated")
                c_rc = time.process_time() - c0
            todo = todo + [(f"calibrate_refit='calibrated' (the default before; kappa {mc.prior_strength_:.3g}; "
                            f"fit CPU {c_rc:.2f} s)", mc, {})]
        if args.climb:
            for label, kw in (("calibrate_search='climb'", {"calibrate_search": "climb"}),
                              ("calibrate_search='climb', calibrate_refit='calibrated'",
                               {"calibrate_search": "climb", "calibrate_refit": "calibrated"})):
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    c0 = time.process_time()
                    mk = ProMP(D, n_basis=20).fit(train, DT, **kw)
                    c_k = time.process_time() - c0
                todo = todo + [(f"{label} ({mk.calibration_['n_evals']} held-out evaluations; fit CPU "
                                f"{c_k:.2f} s, {c_k / c_fit:.1f}x fit(calibrate=False))", mk, {})]
        for mf in args.max_folds:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                c0 = time.process_time()
                mk = ProMP(D, n_basis=20).fit(train, DT, calibrate_max_folds=mf)
                c_k = time.process_time() - c0
            todo = todo + [(f"calibrate_max_folds={mf} ({mk.calibration_['n_evals']} held-out evaluations; fit CPU "
                            f"{c_k:.2f} s, {c_k / c_fit:.1f}x fit(calibrate=False); kappa {mk.prior_strength_:.3g}, "
                            f"refit {_refit_choice(mk.calibration_).split(' ')[0]})", mk, {})]
        if args.loo_select:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                nv, k = loo_select(train)
                ml = ProMP(D, n_basis=20, noise_var=[nv] * D, cov_prior=k).fit(train, DT, calibrate=False)
            todo = todo + [(f"fixed values by exact leave-one-out (noise {nv:g}, cov_prior {k:g})", ml, {})]
        for name, model, kw in todo:
            model = conds[3][1] if model is None else model
            ae, rmse, cv = evaluate(model, test, **kw)
            print(f"{seed} | {name} | {100 * ae:.2f} % | {rmse:.4f} | {cv:.3f}")
            per_condition.setdefault(name.split(" (")[0], []).append((ae, rmse, cv))
        if args.hand_grid:
            cells = hand_grid(train, test)
            for what, col in (("RMSE", 1), ("alpha error", 0)):
                (nv, k), (ae, rmse, cv) = min(cells.items(), key=lambda it: it[1][col])
                print(f"{seed} | best fixed values in hindsight by {what} (noise {nv:.3g}, cov_prior {k:g}; "
                      f"grid sampling) | {100 * ae:.2f} % | {rmse:.4f} | {cv:.3f}")
        for mult in args.refit_multiples:
            mr = ProMP(D, n_basis=20, noise_var=mult * m.predict_noise_var_).fit(train, DT)
            rec = mr.calibration_
            for at, kw in ((f"{mult:g}x", {}), ("the calibrated noise", {"noise_var": m.predict_noise_var_})):
                ae, rmse, cv = evaluate(mr, test, **kw)
                print(f"{seed} | refit at {mult:g}x the calibrated noise (held-out {rec['score_criterion']} criterion "
                      f"{rec['score']:.4f}, kappa {mr.prior_strength_:.3g}), inferred at {at} | {100 * ae:.2f} % | "
                      f"{rmse:.4f} | {cv:.3f}")
        print(f"{seed} | calibrated: noise_var {_fmt(m.predict_noise_var_)} "
              f"(EM residual {_fmt(m.noise_var_)}), kappa {m.prior_strength_:.3g}, "
              f"band factor {_fmt(m.predict_var_scale_)}, "
              f"held-out coverage {c['coverage']:.3f}, {c['n_evals']} evaluations; fit(calibrate=False) {t_fit:.2f} s, fit() {t_cal:.2f} s "
              f"(ratio {t_cal / t_fit:.2f}; CPU time {c_fit:.2f} s, {c_cal:.2f} s, ratio {c_cal / c_fit:.2f}); "
              f"refit multiple {_refit_choice(c)}; "
              f"refit noise raised for a wide weight prior (DoF, before, after, spread before, after): "
              f"{c.get('spread_raised') or 'none'}; warnings: {[str(w.message)[:200] for w in wl]}")
        for crit, mm in others.items():
            print(f"{seed} | criterion '{crit}': noise_var {_fmt(mm.predict_noise_var_)}, kappa "
                  f"{mm.prior_strength_:.3g}, band factor {_fmt(mm.predict_var_scale_)}")
    if len(args.seeds) > 1:
        print(f"over seeds {' '.join(map(str, args.seeds))}: condition | median alpha error (range) | median RMSE "
              f"(range) | coverage range")
        for name, v in per_condition.items():
            a = np.array(v)
            print(f"  {name} | {100 * np.median(a[:, 0]):.2f} % ({100 * a[:, 0].min():.2f}-{100 * a[:, 0].max():.2f}) | "
                  f"{np.median(a[:, 1]):.3f} ({a[:, 1].min():.3f}-{a[:, 1].max():.3f}) | "
                  f"{a[:, 2].min():.3f}-{a[:, 2].max():.3f}")


if __name__ == "__main__":
    main()
