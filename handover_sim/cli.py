"""The ``handover-sim`` command. Thin: every subcommand parses its options and calls one function."""

from __future__ import annotations

import argparse
import sys


def _cmd_render_scene(a: argparse.Namespace) -> None:
    from handover_sim.sim.render import render_scene_image

    path = render_scene_image(a.out, camera=a.camera, width=a.width, height=a.height)
    print(f"wrote {path}")


def _cmd_demos(a: argparse.Namespace) -> None:
    from handover_sim.demos import make_demos

    demos = make_demos(n=a.n, seed=a.seed, progress=not a.quiet)
    demos.save(a.out)
    print(demos.summary())
    print(f"wrote {a.out}")


def _cmd_letters(a: argparse.Namespace) -> None:
    from threadpoolctl import threadpool_limits

    import handover_sim.promp  # noqa: F401  loads numpy's and scipy's BLAS, so the limit reaches both
    from handover_sim.experiments.letters.suite import run_letters

    with threadpool_limits(limits=1):  # many small matrices: one BLAS thread is several times faster
        run_letters(a.out, quick=a.quick, seed=a.seed, progress=not a.quiet)


def _cmd_golf(a: argparse.Namespace) -> None:
    from threadpoolctl import threadpool_limits

    from handover_sim.experiments.golf import run_golf  # loads numpy's and scipy's BLAS before the limit

    with threadpool_limits(limits=1):  # many small matrices: one BLAS thread is several times faster
        run_golf(a.out, quick=a.quick, progress=not a.quiet)


def _cmd_loocv(a: argparse.Namespace) -> None:
    from handover_sim.experiments.handover import run_loocv_cli

    run_loocv_cli(out_dir=a.out, demos_path=a.demos, seed=a.seed, workers=a.workers,
                  stress=a.stress, folds=a.folds, progress=not a.quiet,
                  phase_prior_scale=a.phase_prior_scale, refine=a.refine,
                  representation=a.representation, terminal_correction=a.terminal_correction,
                  methods=tuple(a.methods) if a.methods else None, conditions=a.conditions,
                  n_demos=a.n_demos, n_folds=a.n_folds, observation_model=a.observation_model,
                  calibrate_refit=a.calibrate_refit)


def _cmd_run(a: argparse.Namespace) -> None:
    from handover_sim.experiments.handover import run_main

    run_main(out_dir=a.out, seed=a.seed, workers=a.workers, progress=not a.quiet,
             representation=a.representation, baseline=None if a.baseline == "none" else a.baseline,
             terminal_correction=a.terminal_correction)


def _model_flags(s: argparse.ArgumentParser, *, default: str) -> None:
    s.add_argument("--representation", default=default,
                   help=f"interaction model: joint (the paper's: predicted joints) or task (predicted grasp "
                        f"pose followed by differential IK); default {default}")
    s.add_argument("--terminal-correction", action=argparse.BooleanOptionalAction, default=False,
                   help="the corrections toward the observed cup (default off: the ProMP alone)")


def _observation_model_flag(s: argparse.ArgumentParser) -> None:
    s.add_argument("--observation-model", choices=["hand-set", "calibrated"], default="calibrated",
                   help="the interaction ProMP's noise and prior strength: learned from the training demos "
                        "(default) or the values set by hand before (3 mm / 3 mrad, cov_prior 1e-3)")


def _cmd_sweep(a: argparse.Namespace) -> None:
    from handover_sim.experiments.sweep import SweepConfig, run_sweep

    cfg = SweepConfig(seeds=tuple(a.seeds), conditions=tuple(a.conditions), methods=tuple(a.methods),
                      folds=None if a.folds is None else tuple(a.folds), n_demos=a.n_demos,
                      refine=a.refine, phase_prior_scale=a.phase_prior_scale,
                      representation=a.representation, terminal_correction=a.terminal_correction,
                      observation_model=a.observation_model)
    summary = run_sweep(cfg, a.out, executor=a.executor, workers=a.workers, progress=not a.quiet)
    if summary["n_failed_tasks"]:
        print(f"handover-sim sweep: {summary['n_failed_tasks']} task(s) failed (see {a.out}/summary.json)",
              file=sys.stderr)


def _int_at_least(lo: int, what: str):
    """An argparse type: an int >= ``lo`` (argparse names the option and prints the message)."""
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer {what}, got {text!r}") from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer {what}, got {v}")
        return v
    return parse


_SEED = _int_at_least(0, ">= 0 (a seed)")
_WORKERS = _int_at_least(1, ">= 1 (processes)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="handover-sim", description=__doc__)
    sub = p.add_subparsers(dest="command", required=True)

    s = sub.add_parser("run", help="the main job: demos, LOOCV of all policies, figures, video")
    s.add_argument("--out", default="results")
    s.add_argument("--seed", type=_SEED, default=0)
    s.add_argument("--workers", type=_WORKERS, default=None, help="processes (default: CPU count)")
    _model_flags(s, default="task")
    s.add_argument("--baseline", default="joint",
                   help="representation also evaluated, side by side (results in OUT/baseline_<name>); none: skip")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_run)

    s = sub.add_parser("render-scene", help="render the home scene to a PNG")
    s.add_argument("--out", default="scene.png")
    s.add_argument("--camera", default="overview")
    s.add_argument("--width", type=int, default=1280)
    s.add_argument("--height", type=int, default=720)
    s.set_defaults(func=_cmd_render_scene)

    s = sub.add_parser("demos", help="generate and validate handover demonstrations")
    s.add_argument("--n", type=int, default=22)
    s.add_argument("--seed", type=_SEED, default=0)
    s.add_argument("--out", default="data/demos.npz")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_demos)

    s = sub.add_parser("letters", help="the paper's letter experiments (Sec. IV-A.1, IV-B, IV-C)")
    s.add_argument("--out", default="results/letters")
    s.add_argument("--seed", type=_SEED, default=0)
    s.add_argument("--quick", action="store_true", help="fewer trajectories, for a smoke run")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_letters)

    s = sub.add_parser("golf", help="the paper's golf-putting experiment (Sec. IV-C, Fig. 12)")
    s.add_argument("--out", default="results/golf")
    s.add_argument("--quick", action="store_true", help="2 seeds, fewer strokes, for a smoke run")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_golf)

    s = sub.add_parser("loocv", help="leave-one-out closed-loop evaluation against baselines")
    s.add_argument("--out", default="results/loocv")
    s.add_argument("--demos", default=None, help="demo set .npz (default: make or reuse data/demos.npz)")
    s.add_argument("--seed", type=_SEED, default=0)
    s.add_argument("--workers", type=_WORKERS, default=None)
    s.add_argument("--folds", type=int, nargs="*", default=None, help="only these fold indices")
    s.add_argument("--stress", action="store_true", help="also run the stress conditions")
    s.add_argument("--phase-prior-scale", type=float, default=1.0,
                   help="factor on the phase prior's std before sampling (1 = the paper)")
    s.add_argument("--refine", type=int, default=4,
                   help="rounds of importance resampling of the phase (0 = the paper's prior samples)")
    _model_flags(s, default="task")
    s.add_argument("--methods", nargs="+", default=None,
                   help="only these policies (default: the four of the paper's comparison)")
    s.add_argument("--conditions", nargs="+", default=None,
                   help="stress conditions to run (default: all with --stress, else nominal)")
    s.add_argument("--n-demos", type=int, default=None,
                   help="a demo set of this many from the same generator (data/demos_n<K>_seed<S>.npz); "
                        "above 22 evaluated by 10-fold cross-validation")
    _observation_model_flag(s)
    s.add_argument("--calibrate-refit", choices=["calibrated", "search"], default="calibrated",
                   help="calibrated observation model: the noise under which the weights are refitted, the "
                        "calibrated noise itself (default) or a multiple of it chosen on held-out prefixes "
                        "(the ProMP core's default, ProMP.fit(calibrate_refit='search'))")
    s.add_argument("--n-folds", type=int, default=None,
                   help="K-fold cross-validation with this many folds (default: leave-one-out up to 22 demos)")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_loocv)

    s = sub.add_parser("sweep", help="LOOCV over a grid of demo sets x conditions x methods (process pool or Ray)")
    s.add_argument("--seeds", type=_SEED, nargs="+", default=[0], help="demo-set seeds (each also the LOOCV seed)")
    s.add_argument("--conditions", nargs="+", default=["nominal"],
                   help="nominal and the stress conditions (handover_sim.experiments.handover.STRESS_CONDITIONS)")
    s.add_argument("--methods", nargs="+",
                   default=["online-paper", "online-continuous", "time-aligned", "fixed-phase"])
    s.add_argument("--folds", type=int, nargs="+", default=None, help="held-out demos (default: all)")
    s.add_argument("--n-demos", type=int, default=22, help="demonstrations per demo set")
    s.add_argument("--executor", choices=["process", "ray"], default="process",
                   help='local process pool, or Ray (RAY_ADDRESS if set, else local; pip install "handover_sim[ray]")')
    s.add_argument("--workers", type=_WORKERS, default=None, help="processes / local Ray CPUs (default: CPU count)")
    s.add_argument("--refine", type=int, default=4, help="rounds of importance resampling of the phase")
    s.add_argument("--phase-prior-scale", type=float, default=1.0)
    _model_flags(s, default="task")
    _observation_model_flag(s)
    s.add_argument("--out", default="results/sweep")
    s.add_argument("--quiet", action="store_true")
    s.set_defaults(func=_cmd_sweep)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from handover_sim.errors import HandoverSimError

    try:
        args.func(args)
    except HandoverSimError as e:
        print(f"handover-sim: error: {type(e).__name__}: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
