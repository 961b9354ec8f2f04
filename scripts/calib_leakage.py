"""Leakage of the calibration's leave-one-out priors: the criterion under the shared E-step moments
(one EM on all demos, the held-out demo's moments removed; ``fit(calibrate_loo="shared")``, the
default) against the fit repeated on the K - 1 other demos for every held-out demo (exact
leave-one-out, ``"exact"``) or n warm-started EM iterations on them (``n``), and the values each
chooses. Prints one JSON line per (seed or fold, mode): the chosen noise and kappa, the criterion
(nats per predicted value), evaluations, CPU seconds of the fit; the proxy also the test figures
(median alpha error, RMSE, coverage, as scripts/calib_proxy.py). ``--profile`` adds the criterion
at kappa = 1e-6..1e2 (one per decade) in the second pass, the noise at its choice.

    python scripts/calib_leakage.py proxy --seeds 0 3 5 6 7 8 9 --modes shared exact [--profile]
    python scripts/calib_leakage.py handover --demos DEMOS --folds 0 11 --modes shared exact [--profile]
"""

from __future__ import annotations

import argparse
import functools
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from handover_sim.promp import ProMP  # noqa: E402


PROFILE = []


def _profiling(on):
    """Wrap calibrate.calibrate: at the refit's kappa search, also score kappa = 1e-6..1e2 (the
    noise fixed at its choice) under the same leave-one-out moments; the profile goes to PROFILE."""
    from handover_sim.promp import calibrate as calib
    real = getattr(calib.calibrate, "_real", calib.calibrate)
    if not on:
        calib.calibrate = real
        return

    def wrapped(*a, **kw):
        out = real(*a, **kw)
        if kw.get("profile_targets"):
            kk = dict(kw, kappa_fixed=None)
            prof = []
            for lk in np.arange(-6.0, 2.5, 1.0):
                kk["kappa_fixed"] = 10.0 ** lk
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    prof.append(round(real(*a, **kk)["score"], 4))
            PROFILE.append(prof)
        return out

    wrapped._real = real
    calib.calibrate = wrapped


def _mode(x):
    return x if x in ("shared", "exact") else int(x)


def proxy(seeds, modes, profile=False):
    import calib_proxy as cp
    _profiling(profile)
    for seed in seeds:
        train, test = cp.dataset(seed)
        for mode in modes:
            c0 = time.process_time()
            with warnings.catch_warnings(record=True) as wl:
                warnings.simplefilter("always")
                m = ProMP(2, n_basis=20).fit(train, cp.DT, calibrate_loo=mode)
            cpu = time.process_time() - c0
            ae, rmse, cv = cp.evaluate(m, test)
            c = m.calibration_
            print(json.dumps({"seed": seed, "loo": mode, "alpha_pct": round(100 * ae, 2), "rmse": round(rmse, 4),
                              "coverage": round(cv, 3), "noise_var": [float(f"{v:.3g}") for v in m.predict_noise_var_],
                              "kappa": float(f"{m.prior_strength_:.3g}"), "score": round(c["score"], 4),
                              "evals": c["n_evals"], "cpu_s": round(cpu, 2), "kappa_profile": PROFILE.pop() if PROFILE else None,
                              "warnings": [str(w.message)[:60] for w in wl]}), flush=True)


def handover(demos, folds, modes, representation, profile=False):
    from threadpoolctl import threadpool_limits

    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_setup
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene
    import scipy.linalg  # noqa: F401

    _profiling(profile)
    ds = DemoSet.load(demos)
    scene = HandoverScene()
    kin = ArmKinematics(scene)
    orig = ProMP.fit
    with threadpool_limits(limits=1):
        for fold in folds:
            for mode in modes:
                ProMP.fit = functools.partialmethod(orig, calibrate_loo=mode)
                cfg = LoocvConfig(seed=0, representation=representation, observation_model="calibrated")
                c0 = time.process_time()
                with warnings.catch_warnings(record=True) as wl:
                    warnings.simplefilter("always")
                    _, _, model, _, _ = fold_setup(ds, fold, cfg, scene=scene, kinematics=kin)
                ProMP.fit = orig
                p = model.promp
                c = p.calibration_
                print(json.dumps({"fold": fold, "loo": mode, "cpu_s": round(time.process_time() - c0, 2),
                                  "kappa": p.prior_strength_, "log10_s_dof": c["log10_s_dof"],
                                  "wrist_noise_mm": np.round(1000 * np.sqrt(p.predict_noise_var_[:3]), 2).tolist(),
                                  "score": round(c["score"], 4), "evals": c["n_evals"],
                                  "kappa_profile": PROFILE.pop() if PROFILE else None,
                                  "warnings": [str(w.message)[:100] for w in wl]}), flush=True)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("proxy")
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--modes", nargs="+", default=["shared", "exact", "1"])
    h = sub.add_parser("handover")
    h.add_argument("--demos", required=True)
    h.add_argument("--folds", type=int, nargs="+", default=[0])
    h.add_argument("--modes", nargs="+", default=["shared", "exact", "1"])
    h.add_argument("--representation", default="task")
    for q in (p, h):
        q.add_argument("--profile", action="store_true",
                       help="score kappa = 1e-6..1e2 at the refit (noise at its choice) under each mode")
    a = ap.parse_args(argv)
    modes = [_mode(x) for x in a.modes]
    if a.cmd == "proxy":
        proxy(a.seeds, modes, a.profile)
    else:
        handover(a.demos, a.folds, modes, a.representation, a.profile)


if __name__ == "__main__":
    main()
