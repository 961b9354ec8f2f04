"""Learning curve of the handover: success and grasp error against the number of demonstrations K,
per representation of the interaction model (the ProMP alone unless --terminal-correction).

For every K of ``--ks`` and representation of ``--representations`` this runs
``handover-sim loocv --n-demos K --representation R`` (demo sets of K from the same generator and
seed, ``data/demos_n<K>_seed<S>.npz``; leave-one-out up to 22 demos, 10-fold cross-validation
above) into ``OUT/<R>_n<K>/``, unless that directory already holds a ``loocv.json`` of the same
settings, then draws ``OUT/learning_curve.png`` (successes / K and median grasp error of the
successes against K) and writes ``OUT/learning_curve.json``.

    python scripts/learning_curve.py --out results/learning_curve --ks 10 22 50 100 \\
        --methods online-continuous --workers 2
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main(argv=None) -> int:
    from handover_sim._io import atomic_path
    from handover_sim.experiments.handover import run_loocv_cli

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="results/learning_curve")
    ap.add_argument("--ks", type=int, nargs="+", default=[10, 22, 50, 100])
    ap.add_argument("--representations", nargs="+", default=["joint", "task"])
    ap.add_argument("--methods", nargs="+", default=["online-continuous"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--terminal-correction", action=argparse.BooleanOptionalAction, default=False)
    ap.add_argument("--observation-model", choices=["calibrated", "hand-set"], default="calibrated")
    a = ap.parse_args(argv)

    out = Path(a.out)
    rows = []
    for rep in a.representations:
        for k in a.ks:
            d = out / f"{rep}_n{k}"
            f = d / "loocv.json"
            doc = json.loads(f.read_text()) if f.exists() else None
            cfg = doc["config"] if doc else None
            same = (cfg is not None and cfg["representation"] == rep and cfg["seed"] == a.seed
                    and cfg["terminal_correction"] == a.terminal_correction
                    and cfg.get("observation_model", "hand-set") == a.observation_model
                    and set(a.methods) <= set(cfg["methods"]) and doc["demos"]["n"] == k)
            if not same:
                print(f"--- {rep}, K = {k}")
                run_loocv_cli(out_dir=d, seed=a.seed, workers=a.workers, progress=False, representation=rep,
                              terminal_correction=a.terminal_correction, methods=tuple(a.methods), n_demos=k,
                              observation_model=a.observation_model)
                doc = json.loads(f.read_text())
            for m in a.methods:
                st = doc["summary"][m]
                rows.append({"representation": rep, "K": k, "method": m, "successes": st["successes"], "n": st["n"],
                             "grasp_error_median": st["grasp_error"]["median"],
                             "n_folds": doc["config"].get("n_folds"), "outcomes": st["outcomes"]})
                med = st["grasp_error"]["median"]
                print(f"{rep:>6} K={k:<4} {m:<18} {st['successes']}/{st['n']}  median grasp error "
                      + ("-" if med is None else f"{100 * med:.2f} cm"))
    out.mkdir(parents=True, exist_ok=True)
    with atomic_path(out / "learning_curve.json") as tmp:
        tmp.write_text(json.dumps({"seed": a.seed, "terminal_correction": a.terminal_correction,
                                   "observation_model": a.observation_model, "rows": rows}, indent=1))

    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(9.6, 3.8))
    for rep in a.representations:
        for m in a.methods:
            r = sorted((x for x in rows if x["representation"] == rep and x["method"] == m), key=lambda x: x["K"])
            ks = [x["K"] for x in r]
            label = f"{rep}, {m}"
            ax0.plot(ks, [x["successes"] / x["n"] for x in r], marker="o", label=label)
            ax1.plot(ks, [float("nan") if x["grasp_error_median"] is None else 100 * x["grasp_error_median"]
                          for x in r], marker="o", label=label)
    ax0.set_xlabel("demonstrations K")
    ax0.set_ylabel("success rate")
    ax0.set_ylim(-0.02, 1.02)
    ax1.set_xlabel("demonstrations K")
    ax1.set_ylabel("median grasp error (cm)")
    ax1.set_yscale("log")
    ax1.axhline(0.8, color="0.3", ls="--", lw=0.8, label="0.8 cm")
    for ax in (ax0, ax1):
        ax.set_xscale("log")
        ax.xaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_xticks(a.ks, [str(k) for k in a.ks])
    ax0.legend(fontsize=7)
    fig.suptitle(f"ProMP {'with' if a.terminal_correction else 'alone (no terminal correction)'}, seed {a.seed}; "
                 "leave-one-out up to 22 demos, 10-fold above", fontsize=9)
    fig.tight_layout()
    with atomic_path(out / "learning_curve.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    print(f"wrote {out / 'learning_curve.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
