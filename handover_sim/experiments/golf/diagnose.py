"""Why two phase parameters do or do not help on the putting data: the measurements the README quotes.

    python -m handover_sim.experiments.golf.diagnose [--seeds 0 1 2 3 4]

Per seed (the data of :func:`run_golf_seed` for that seed, `calibrate=False` fits so that the
figures do not depend on the calibration):

* how predictable the downswing time is from the backswing time on the test strokes: RMS of the
  proportional rule down = c back (the one-parameter model's assumption; c fitted on the training
  strokes), of the best affine rule, and of the training mean;
* the one-parameter model's RMS (cm) with its estimated phase and with the true duration given
  (``alpha = 1 / T``), and its mean absolute duration error;
* the spread of the phase at the top of the backswing over the training strokes (z_top sd) under
  the linear phase, after the two-parameter EM's registration (`promp.learn_phase.register_phases`) and
  after its EM, for both time bases, with the fitted alpha sd / mean and the EM's iterations.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np


def diagnose_seed(seed: int) -> dict:
    """The figures above for one seed; dict of floats and small lists."""
    from handover_sim.experiments.golf.data import make_putts
    from handover_sim.experiments.golf.study import GolfConfig, alignment, multi_phase, observed_rows
    from handover_sim.experiments.letters.common import seeds
    from handover_sim.experiments.letters.evaluate import prediction_band, rms_error
    from handover_sim.promp import ProMP, learn_phase

    cfg = GolfConfig(calibrate=False)
    s_data, s_one, s_two, s_pred = seeds(int(seed), 4)
    d = make_putts(cfg.data, rng=s_data)
    tr, te = d.train_idx, d.test_idx
    b, w = d.back_time, d.down_time
    c = float(np.sum(b[tr] * w[tr]) / np.sum(b[tr] ** 2))
    aff = np.polyfit(b[tr], w[tr], 1)
    out: dict = {"seed": int(seed), "corr_back_down_train": float(np.corrcoef(b[tr], w[tr])[0, 1]),
                 "down_rms_ms": {"proportional": 1e3 * float(np.sqrt(np.mean((w[te] - c * b[te]) ** 2))),
                                 "affine": 1e3 * float(np.sqrt(np.mean((w[te] - np.polyval(aff, b[te])) ** 2))),
                                 "train_mean": 1e3 * float(np.sqrt(np.mean((w[te] - w[tr].mean()) ** 2)))}}
    train, dt = d.train(), d.dt
    tests, truth = d.test(), [d.truth[i] for i in te]
    H = max(max(len(y) for y in train), max(len(y) for y in truth))
    one = ProMP(3, n_basis=cfg.n_basis).fit(train, dt, max_iter=cfg.em_max_iter, rng=s_one, calibrate=False)
    est, orc, derr = [], [], []
    for y, yt in zip(tests, truth):
        T, m = len(yt), observed_rows(y)
        p = one.predict(y[:m], dt, n_samples=cfg.n_samples, rng=s_pred, horizon=H)
        est.append(100 * rms_error(prediction_band(p, H)[0][:T], yt, slice(m, T)))
        q = one.predict(y[:m], dt, alpha=1.0 / ((T - 1) * dt), horizon=H)
        orc.append(100 * rms_error(prediction_band(q, H)[0][:T], yt, slice(m, T)))
        derr.append(abs(p.duration - (T - 1) * dt))
    out["one_rms_cm"] = {"estimated_phase": float(np.mean(est)), "true_duration": float(np.mean(orc))}
    out["one_abs_duration_error_ms"] = 1e3 * float(np.mean(derr))
    out["z_top_sd"] = {"linear": alignment(one, d)["z_top_sd"]}
    dur = np.array([(len(y) - 1) * dt for y in train])
    for basis in ("t_max", "durations"):
        c2 = dataclasses.replace(cfg, phase_basis=basis)
        ph = multi_phase(c2, dur)
        two = ProMP(3, n_basis=cfg.n_basis, phase=ph)
        a0 = np.stack([ph.alpha_from_demo(len(y), dt) for y in train])
        reg = learn_phase.register_phases(train, dt, two.basis_, ph, a0, ridge=two.ridge)
        z_reg = [ph.z(a, int(d.lengths[i]), dt)[0, d.top_row[i]] for a, i in zip(reg, tr)]
        two.fit(train, dt, max_iter=cfg.em_max_iter, rng=s_two, calibrate=False)
        out["z_top_sd"][basis] = {"registered": float(np.std(z_reg)), "em": alignment(two, d)["z_top_sd"],
                                  "alpha_sd_over_mean": (np.sqrt(np.diag(two.Sigma_alpha_)) / two.mu_alpha_).tolist(),
                                  "em_iterations": int(two.n_iter_)}
    return out


def main(argv=None) -> int:
    from threadpoolctl import threadpool_limits

    p = argparse.ArgumentParser(prog="python -m handover_sim.experiments.golf.diagnose", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    a = p.parse_args(argv)
    with threadpool_limits(limits=1):
        for s in a.seeds:
            r = diagnose_seed(s)
            dr, z = r["down_rms_ms"], r["z_top_sd"]
            print(f"seed {s}: downswing time from the backswing time, test RMS: proportional {dr['proportional']:.0f} ms, "
                  f"affine {dr['affine']:.0f} ms, training mean {dr['train_mean']:.0f} ms "
                  f"(corr(back, down) on the training strokes {r['corr_back_down_train']:.2f})")
            print(f"  one parameter: {r['one_rms_cm']['estimated_phase']:.2f} cm with its phase estimate, "
                  f"{r['one_rms_cm']['true_duration']:.2f} cm with the true duration; mean |duration error| "
                  f"{r['one_abs_duration_error_ms']:.0f} ms")
            for basis in ("t_max", "durations"):
                zb = z[basis]
                print(f"  z_top sd: linear {z['linear']:.3f}; two parameters, {basis} basis: registered "
                      f"{zb['registered']:.3f}, after the EM {zb['em']:.3f} ({zb['em_iterations']} iterations), "
                      f"alpha sd / mean {np.round(zb['alpha_sd_over_mean'], 2).tolist()}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
