"""The leave-one-out evaluation over a demo set (paper Sec. IV-A.2, Fig. 6-7), and the commands.

:func:`run_loocv` runs :func:`~handover_sim.experiments.handover.folds.run_fold` for every fold in
parallel processes and summarizes; :func:`run_loocv_cli` is ``handover-sim loocv`` and
:func:`run_main` is ``handover-sim run`` (demos, LOOCV, figures, video). Wall-clock figures (policy
time per update) go to ``loocv_timing.json``, not to ``loocv.json``.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments.handover.config import SCHEMA, STRESS_CONDITIONS, LoocvConfig
from handover_sim.experiments.handover.folds import run_fold
from handover_sim.experiments.handover.metrics import summarize
from handover_sim.experiments.handover.report import format_comparison, format_stress_summary, format_table, \
    write_results, write_stress_summary, write_text
from handover_sim.policy.model import CALIBRATION_REFIT, check_representation

__all__ = ["run_loocv", "run_loocv_cli", "run_main"]


_MODELS: dict = {}  # per worker process and demo set: the models of the last training set (see fold_setup)


def _fold_job(args):
    """One fold under each of ``configs``, in order: a list of FoldResults. Configs with the same
    :func:`~handover_sim.experiments.handover.folds.fit_key` share one fitted model."""
    demos_path, fold, configs, keep = args
    from handover_sim.demos import DemoSet

    demos = DemoSet.load(demos_path)
    cache = _MODELS.setdefault(str(demos_path), {})
    if len(_MODELS) > 1:  # another demo set: forget the old one's model
        for k in [k for k in _MODELS if k != str(demos_path)]:
            del _MODELS[k]
    return [run_fold(demos, fold, cfg, keep_artifacts=k, model_cache=cache) for cfg, k in zip(configs, keep)]


def init_worker() -> None:
    """A LOOCV or sweep worker process: the ProMP core's per-demo thread pool off (the workers already
    share the cores; the results are the same either way)."""
    from handover_sim.promp._threads import set_threads

    set_threads(1)


def _executor(workers: int):
    """A pool of ``workers`` spawned LOOCV worker processes."""
    import multiprocessing as mp

    return ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                               initializer=init_worker)


class _Pending:
    """The fold jobs of one or more LOOCVs on one demo set (one config each, and for each the folds
    whose artifacts to keep), submitted to a pool (or run on :meth:`collect` without one). A job is
    one fold under every config, so that the conditions of a fold fit its model once."""

    def __init__(self, demos_path, configs, folds, keep_artifacts, executor=None):
        from handover_sim.demos import DemoSet

        self.demos_path = demos_path
        self.configs = configs = list(configs)
        self.demos = demos = DemoSet.load(demos_path)
        folds = list(range(len(demos))) if folds is None else sorted(set(int(f) for f in folds))
        for f in folds:
            if not 0 <= f < len(demos):
                raise InvalidInputError(f"fold indices must be in [0, {len(demos)}), got {f}")
        if len(keep_artifacts) != len(configs):
            raise InvalidInputError(f"one tuple of folds to keep per config: {len(configs)} configs, "
                                    f"got {len(keep_artifacts)} tuples")
        keep = [{int(f) for f in k} for k in keep_artifacts]
        self.jobs = [(str(demos_path), f, tuple(configs), tuple(f in k for k in keep)) for f in folds]
        self.futures = None if executor is None else [executor.submit(_fold_job, j) for j in self.jobs]

    def collect(self, progress: bool) -> list[dict[str, Any]]:
        """Wait for (or run) the folds and summarize them: one result per config (see
        :func:`run_loocv`)."""
        per_fold = []
        desc = "LOOCV " + ", ".join(c.condition for c in self.configs)
        bar = _progress(len(self.jobs), progress, desc)
        if self.futures is None:
            for job in self.jobs:
                per_fold.append(_fold_job(job))
                bar.update(1)
        else:
            for fut in self.futures:
                per_fold.append(fut.result())
                bar.update(1)
        bar.close()
        return [self._summary(config, sorted((r[i] for r in per_fold), key=lambda r: r.fold))
                for i, config in enumerate(self.configs)]

    def _summary(self, config: LoocvConfig, results: list) -> dict[str, Any]:
        records = [rec for r in results for rec in r.records]
        timing = {m: [r.timing[m] for r in results if r.timing.get(m) is not None] for m in config.methods}
        return {
            "schema": SCHEMA,
            "config": asdict(config),
            "demos": {"path": str(self.demos_path), "n": len(self.demos), "scene_version": self.demos.scene_version},
            "folds": records,
            "models": [r.model for r in results],
            "summary": summarize(records, config.methods),
            "timing": {m: {"policy_ms_median": float(np.median(v)) if v else None,
                           "per_fold": v} for m, v in timing.items()},
            "artifacts": {r.fold: r.artifacts for r in results if r.artifacts is not None},
        }


def run_loocv(demos_path: str | os.PathLike, config: LoocvConfig = LoocvConfig(), *,
              folds: list[int] | None = None, workers: int | None = None,
              progress: bool = True, keep_artifacts: tuple[int, ...] = ()) -> dict[str, Any]:
    """Run the LOOCV over the demo set at ``demos_path``; folds in parallel processes.

    Parameters
    ----------
    keep_artifacts : tuple of int
        Folds whose :class:`~handover_sim.experiments.handover.folds.FoldArtifacts` to return (for
        figures), under ``"artifacts"`` (fold -> artifacts).

    Returns
    -------
    dict
        ``{"schema", "config", "demos", "folds": [records sorted by fold, method], "models": [the
        observation model of each fold's interaction model, sorted by fold], "summary", "timing",
        "artifacts"}``. ``schema`` to ``summary`` are a deterministic function of the demo set and
        ``config``.
    """
    return _run_pending(_Pending(demos_path, [config], folds, [keep_artifacts]), workers, progress)[0]


def _run_pending(pending: _Pending, workers: int | None, progress: bool) -> list[dict[str, Any]]:
    """Run ``pending``'s jobs on ``workers`` processes (in this one if 1)."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(pending.jobs)))
    if workers == 1:
        return pending.collect(progress)
    with _executor(workers) as ex:
        pending.futures = [ex.submit(_fold_job, j) for j in pending.jobs]
        return pending.collect(progress)


def _progress(total: int, enabled: bool, desc: str):
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, unit="fold")


def _ensure_demos(path, *, seed: int, progress: bool, n: int = 22, executor=None) -> Path:
    """The demo set of ``n`` for ``seed`` at ``path``, made if the file is missing or was made otherwise
    (on ``executor``'s processes if given)."""
    from handover_sim.demos import ensure_demos

    got = ensure_demos(path, n=n, seed=seed, progress=progress, executor=executor)
    if got.made:
        print(f"made a new demo set ({n} demos, seed {seed}) at {got.path}: {got.reason}")
    else:
        print(f"reusing the demo set at {got.path} ({n} demos, seed {seed}, same generator and scene)")
    return got.path


#: demo sets up to this size are evaluated leave-one-out; larger ones by K-fold (``LARGE_SET_FOLDS``)
LOOCV_MAX_DEMOS = 22
LARGE_SET_FOLDS = 10


def run_loocv_cli(*, out_dir="results/loocv", demos_path=None, seed=0, workers=None, stress=False,
                  folds=None, progress=True, phase_prior_scale: float = 1.0,
                  refine: int = 4, keep_artifacts: tuple[int, ...] = (), representation: str = "task",
                  terminal_correction: bool = False, methods: tuple[str, ...] | None = None,
                  conditions=None, n_demos: int | None = None, n_folds: int | None = None,
                  observation_model: str = "calibrated",
                  calibrate_refit: str = CALIBRATION_REFIT) -> dict[str, Any]:
    """``handover-sim loocv``: nominal LOOCV (and the stress conditions), tables printed and written.

    ``keep_artifacts``: folds of the nominal condition whose artifacts to keep (see :func:`run_loocv`).
    ``methods``: policy names (default the config's); ``conditions``: stress conditions to run
    (default all with ``stress``, else nominal only).
    ``observation_model``: "calibrated" or "hand-set"; ``calibrate_refit``: "calibrated" or
    "search" (see :class:`LoocvConfig`).
    ``n_demos``: a demo set of that many from the same generator (``data/demos_n<K>_seed<S>.npz``,
    made or reused; default ``data/demos.npz`` of 22); sets above :data:`LOOCV_MAX_DEMOS` are
    evaluated by :data:`LARGE_SET_FOLDS`-fold cross-validation unless ``n_folds`` says otherwise.
    """
    from handover_sim.policy import POLICY_NAMES

    check_representation(representation)  # before any demos are made
    if methods is not None:
        for m in methods:
            if m not in POLICY_NAMES:
                raise UnknownNameError("policy", m, POLICY_NAMES)
    if n_demos is not None:
        if not isinstance(n_demos, int) or n_demos < 3:
            raise InvalidInputError(f"n_demos must be an int >= 3, got {n_demos!r}")
        if demos_path is not None:
            raise InvalidInputError("give either a demo set (demos_path) or n_demos, got both")
        demos_path = _ensure_demos(f"data/demos_n{n_demos}_seed{seed}.npz", n=n_demos, seed=seed,
                                   progress=progress)
        if n_folds is None and n_demos > LOOCV_MAX_DEMOS:
            n_folds = LARGE_SET_FOLDS
    demos_path = demos_path or _ensure_demos("data/demos.npz", seed=seed, progress=progress)
    if conditions is None:
        conditions = STRESS_CONDITIONS if stress else ("nominal",)
    extra = {} if methods is None else {"methods": tuple(methods)}
    configs = [LoocvConfig(seed=seed, condition=cond, phase_prior_scale=phase_prior_scale, refine=refine,
                           representation=representation, terminal_correction=terminal_correction,
                           n_folds=n_folds, observation_model=observation_model,
                           calibrate_refit=calibrate_refit, **extra)
               for cond in dict.fromkeys(conditions)]
    # fold-major: a job runs one fold under every condition, fitting its model once
    t0 = time.perf_counter()
    keep = [tuple(keep_artifacts) if c.condition == "nominal" else () for c in configs]
    all_res = _run_pending(_Pending(demos_path, configs, folds, keep), workers, progress)
    wall = time.perf_counter() - t0
    what = "" if len(configs) == 1 else f"of all {len(configs)} conditions, run together"
    results = {}
    for cfg, res in zip(configs, all_res):
        _report(res, out_dir, "loocv" if cfg.condition == "nominal" else f"stress_{cfg.condition}", wall,
                workers, what=what)
        results[cfg.condition] = res
    if stress or len(conditions) > 1:
        print(format_stress_summary(results))
        write_stress_summary(results, out_dir)
    return results


def run_main(*, out_dir="results", seed=0, workers=None, progress=True, representation: str = "task",
             baseline: str | None = "joint", terminal_correction: bool = False) -> dict[str, Any]:
    """``handover-sim run``: make or reuse the demos, LOOCV, table, figures and a video in ``out_dir``.

    The main LOOCV uses ``representation`` (its results in ``out_dir``, with the figures); the
    ``baseline`` representation (None: none) is evaluated the same way into
    ``out_dir/baseline_<name>/``, and ``comparison.txt`` puts their success counts side by side.
    The figures' folds keep their artifacts in the LOOCV, so the figures need not run them again.
    Both LOOCVs' folds go to one pool of ``workers`` processes; the figures and the video are made
    in this process as soon as the main LOOCV is complete, while the pool runs the baseline's
    folds. The results are those of the two LOOCVs run one after the other.
    """
    check_representation(representation)
    if baseline is not None:
        check_representation(baseline)
    from handover_sim.demos import DemoSet
    from handover_sim.experiments.handover.figures import choose_folds, make_all

    t0 = time.perf_counter()
    out = Path(out_dir)
    cfg = LoocvConfig(seed=seed, condition="nominal", representation=representation,
                      terminal_correction=terminal_correction)
    base_cfg = None
    if baseline is not None and baseline != representation:
        base_cfg = LoocvConfig(seed=seed, condition="nominal", representation=baseline,
                               terminal_correction=terminal_correction)
    workers = max(1, workers or os.cpu_count() or 1)
    ex = _executor(workers) if workers > 1 else None  # for the demos too, if they are made
    try:
        demos_path = _ensure_demos(out / "demos.npz", seed=seed, progress=progress, executor=ex)
        shown = choose_folds(DemoSet.load(demos_path))
        tm = time.perf_counter()
        main = _Pending(demos_path, [cfg], None, [tuple(shown.values())], executor=ex)
        base = None if base_cfg is None else _Pending(demos_path, [base_cfg], None, [()], executor=ex)
        nominal = main.collect(progress)[0]
        _report(nominal, out, "loocv", time.perf_counter() - tm, workers)
        paths = make_all(nominal, out, shown=shown)  # while the pool runs the baseline's folds
        if base is not None:
            base_res = base.collect(progress)[0]
            _report(base_res, out / f"baseline_{baseline}", "loocv", time.perf_counter() - tm, workers,
                    what="since the start of both")
            text = format_comparison({representation: nominal, f"{baseline} (baseline)": base_res})
            write_text(out / "comparison.txt", text + "\n")
            print(text)
    finally:
        if ex is not None:
            ex.shutdown(cancel_futures=True)
    for p in paths:
        print(f"wrote {p}")
    print(f"handover-sim run: {time.perf_counter() - t0:.0f} s in all")
    return nominal


def _report(res: dict, out_dir, stem: str, wall: float, workers, *, what: str = "") -> None:
    """Write a LOOCV's results and print its table and wall time."""
    write_results(res, out_dir, stem=stem)
    print(format_table(res))
    print(f"wall time: {wall:.1f} s{' ' + what if what else ''} ({len(set(r['fold'] for r in res['folds']))} "
          f"folds, {len(res['config']['methods'])} methods, workers={workers or os.cpu_count()})\n")
