"""Dump the calibration's choices on fixed training sets, and compare two dumps.

Sets: the proxy seeds (`scripts/calib_proxy.py`'s 20 training demos), the handover's interaction
model of some LOOCV folds (task representation, calibrated observation model, as the LOOCV fits
it) and the letters' IV-A.1 training set (`run_phase_estimation`'s, seed 0). Per set the dump
holds the chosen values (noise, kappa, per-DoF factors, the never-observed DoFs' noise), the
search's trace (every candidate scored, with its criterion), the fitted model's inference
moments (as exact hex floats and a digest) and the calibration's CPU time::

    python scripts/calib_choices.py dump --out before.json [--proxy 0 3 5 6 7 8 9]
        [--handover /work/sweep-task/demos/seed_0.npz:0:0,11 ...] [--letters]
    python scripts/calib_choices.py compare before.json after.json

``compare`` checks that the choices, the candidates of each trace and the fitted moments are
identical, and prints the largest change of a criterion value (the criterion's last bits may
differ when it is computed another way) and the calibration times side by side.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parent))


def _hex(a):
    return [float(x).hex() for x in np.ravel(np.asarray(a, dtype=float))]


def _digest(*arrays):
    h = hashlib.sha256()
    for a in arrays:
        h.update(np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes())
    return h.hexdigest()[:16]


def record(promp, cpu):
    c = promp.calibration_
    return {"noise_var": _hex(promp.predict_noise_var_), "prior_strength": float(promp.prior_strength_).hex(),
            "log10_s": c.get("log10_s"), "log10_s_dof": c.get("log10_s_dof"), "log10_kappa": c.get("log10_kappa"),
            "noise_at_floor": c.get("noise_at_floor"), "edge": c.get("edge"), "n_evals": c["n_evals"],
            "refit_iter": c.get("refit_iter"), "score": c["score"],
            "trace": c["trace"], "trace_refit": c.get("trace_refit"),
            "moments": _digest(promp.mu_w_predict_, promp.Sigma_w_predict_, promp.predict_noise_var_),
            "calibration_s": c["seconds"], "fit_cpu_s": cpu}


def dump_proxy(seeds):
    import calib_proxy as cp
    from handover_sim.promp import ProMP

    out = {}
    for s in seeds:
        train, _ = cp.dataset(s)
        c0 = time.process_time()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = ProMP(2, n_basis=20).fit(train, cp.DT)
        out[f"proxy{s}"] = record(m, time.process_time() - c0)
        print(f"proxy {s}: {out[f'proxy{s}']['calibration_s']:.2f} s", flush=True)
    return out


def dump_handover(specs):
    from threadpoolctl import threadpool_limits

    import scipy.linalg  # noqa: F401  (scipy's OpenBLAS loaded before the thread limit, as run_fold)
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover import LoocvConfig, fold_setup
    from handover_sim.sim.ik import ArmKinematics
    from handover_sim.sim.scene import HandoverScene

    scene = HandoverScene()
    kin = ArmKinematics(scene)
    out = {}
    with threadpool_limits(limits=1):
        for spec in specs:
            path, seed, folds = spec.split(":")
            ds = DemoSet.load(path)
            for fold in (int(f) for f in folds.split(",")):
                cfg = LoocvConfig(seed=int(seed), representation="task", observation_model="calibrated")
                c0 = time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    _, _, model, _, _ = fold_setup(ds, fold, cfg, scene=scene, kinematics=kin)
                key = f"handover_s{seed}_f{fold}"
                out[key] = record(model.promp, time.process_time() - c0)
                print(f"{key}: {out[key]['calibration_s']:.2f} s", flush=True)
    return out


def dump_letters():
    from handover_sim.experiments.letters.common import seeds
    from handover_sim.experiments.letters.data import make_letters
    from handover_sim.experiments.letters.phase_estimation import PhaseEstimationConfig
    from handover_sim.promp import ProMP

    cfg = PhaseEstimationConfig()
    s_data, s_fit, _ = seeds(0, 3)  # as run_phase_estimation(rng=0)
    data = make_letters(cfg.data, rng=s_data)
    c0 = time.process_time()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        m = ProMP(2, n_basis=cfg.n_basis).fit(data.train(), data.dt, method=cfg.method, rng=s_fit)
    out = {"letters_IVA1": record(m, time.process_time() - c0)}
    print(f"letters: {out['letters_IVA1']['calibration_s']:.2f} s", flush=True)
    return out


CHOICE_KEYS = ("noise_var", "prior_strength", "log10_s", "log10_s_dof", "log10_kappa", "noise_at_floor", "edge",
               "refit_iter", "moments")


def compare(a_path, b_path):
    A, B = (json.loads(Path(p).read_text()) for p in (a_path, b_path))
    ok = True
    print("| set | choices | trace candidates | max abs / relative criterion change | calibration s before / after |")
    print("|---|---|---|---|---|")
    for k in A:
        if k not in B:
            print(f"| {k} | missing in {b_path} | | | |")
            ok = False
            continue
        a, b = A[k], B[k]
        same = all(a[c] == b[c] for c in CHOICE_KEYS)
        diffs = [c for c in CHOICE_KEYS if a[c] != b[c]]
        cand = "same"
        dmax = abs(a["score"] - b["score"])
        rmax = dmax / max(abs(a["score"]), 1e-300)
        for t in ("trace", "trace_refit"):
            ta = {json.dumps(x[:3]): x[3] for x in (a[t] or [])}
            tb = {json.dumps(x[:3]): x[3] for x in (b[t] or [])}
            if list(ta) != list(tb):
                cand = f"differ ({t}: {len(ta)} / {len(tb)}; common {len(set(ta) & set(tb))})"
            for key in set(ta) & set(tb):
                x, y = ta[key], tb[key]
                if np.isfinite(x) or np.isfinite(y):
                    dmax = max(dmax, abs(x - y))
                    rmax = max(rmax, abs(x - y) / max(abs(x), 1e-300))
        ok &= same
        print(f"| {k} | {'identical' if same else 'DIFFER: ' + ', '.join(diffs)} | {cand} | {dmax:.1e} / {rmax:.1e} | "
              f"{a['calibration_s']:.2f} / {b['calibration_s']:.2f} |")
    print("all choices identical" if ok else "SOME CHOICES DIFFER")
    return 0 if ok else 1


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    d = sub.add_parser("dump")
    d.add_argument("--out", required=True)
    d.add_argument("--proxy", type=int, nargs="*", default=[])
    d.add_argument("--handover", nargs="*", default=[], help="DEMOS.npz:SEED:FOLD[,FOLD...]")
    d.add_argument("--letters", action="store_true")
    c = sub.add_parser("compare")
    c.add_argument("a")
    c.add_argument("b")
    a = ap.parse_args(argv)
    if a.cmd == "compare":
        return compare(a.a, a.b)
    out = {}
    out.update(dump_proxy(a.proxy))
    if a.handover:
        out.update(dump_handover(a.handover))
    if a.letters:
        out.update(dump_letters())
    from handover_sim._io import atomic_path

    with atomic_path(a.out) as tmp:
        tmp.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
