"""Sweeps of the handover evaluation over a grid: demo-set seeds x conditions x methods x folds.

One task is one (demo-set seed, fold, condition): it runs every method of the sweep on the held-out
demonstration, exactly as the LOOCV's fold runner does (:func:`fold_records` is the one place the
sweep touches the handover experiment). The tasks of a (seed, fold) run as one job, one after the
other in one worker, and share the fold's interaction ProMP, learned once (its fit does not depend
on the condition, except through the sensor noise, which is part of the cache's key). A task's
randomness comes only from its coordinates: the LOOCV seed of a task is its demo-set seed, and the
fold runner derives the fit, noise and policy seeds from (seed, fold, method name). So a task's
records do not depend on the executor, the number of workers or the order in which tasks run, and
a sweep over demo set ``s`` gives, for each of its methods, the records of
``handover-sim loocv`` with that method (in any list) on the demo set made with seed ``s``, and with
the default four methods those of ``handover-sim run --seed s``.

Layout of a sweep folder ``DIR``::

    DIR/demos/seed_<s>.npz       every demo set, made once per seed and shared by its tasks
    DIR/tasks/<task id>.json     one file per task, written atomically when the task returns
    DIR/summary.json, .csv       schema-versioned summary, config included (see sweep_report)
    DIR/paired.csv, summary.png  paired differences between methods; the figure
    DIR/sweep_run.json           wall times, executor and workers (not deterministic)

A rerun with the same config skips the tasks whose file says ``ok`` and retries failed ones; a
killed run loses only the jobs in flight (each the unfinished conditions of one fold). Executors:
``"process"`` (a local process pool, the default) or ``"ray"`` (remote tasks on the cluster at
``RAY_ADDRESS`` if set, else a local Ray); Ray is imported only inside the Ray executor
(``pip install "handover_sim[ray]"``).
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from handover_sim._io import atomic_path
from handover_sim.errors import HandoverSimError, InvalidInputError, UnknownNameError
from handover_sim.experiments.handover.config import OBSERVATION_MODELS, STRESS_CONDITIONS
from handover_sim.policy import POLICY_NAMES

__all__ = [
    "SweepConfig",
    "SweepConfigMismatchError",
    "Task",
    "fold_records",
    "run_sweep",
    "tasks_of",
    "TASK_SCHEMA",
    "EXECUTORS",
]

TASK_SCHEMA = "handover_sim.sweep_task/1"
EXECUTORS = ("process", "ray")
# the handover experiment's own lists, in its canonical order (one source for each)
_METHODS = POLICY_NAMES
_CONDITIONS = STRESS_CONDITIONS


class SweepConfigMismatchError(HandoverSimError, ValueError):
    """A sweep folder holds tasks made with other settings than the ones asked for."""


def fold_records(demos, fold: int, *, seed: int, condition: str, methods: tuple[str, ...],
                 refine: int, phase_prior_scale: float, representation: str = "task",
                 terminal_correction: bool = False, observation_model: str = "calibrated"
                 ) -> tuple[list[dict], dict, dict]:
    """The handover experiment's fold runner, as the sweep uses it (the one adapter to port).

    Returns
    -------
    records : list of dict
        One JSON-ready record per method (the LOOCV's records, unrounded).
    config : dict
        The LOOCV config the fold ran with.
    model : dict
        The observation model of the fold's interaction model (``folds.model_record``, as
        ``loocv.json``'s "models" entry). A runner may return (records, config) alone: the task
        file's "model" is then null.
    """
    from handover_sim.experiments.handover import LoocvConfig, run_fold

    cfg = LoocvConfig(methods=tuple(methods), seed=int(seed), condition=condition, refine=int(refine),
                      phase_prior_scale=float(phase_prior_scale), representation=representation,
                      terminal_correction=bool(terminal_correction), observation_model=observation_model)
    if _FIT_CACHE.get("demos") is not demos:  # the cache holds the set itself, so its id is never reused
        _FIT_CACHE.clear()
        _FIT_CACHE.update(demos=demos, models={})
    res = run_fold(demos, int(fold), cfg, model_cache=_FIT_CACHE["models"])
    return res.records, asdict(cfg), res.model


# per process: the demo set of the last fold_records call and the models of its last training set,
# so that the conditions of a fold, run one after the other (one job), fit the model once
_FIT_CACHE: dict[str, Any] = {}


@dataclass(frozen=True)
class SweepConfig:
    """The grid and the evaluation settings of a sweep (written into the summary).

    Attributes
    ----------
    seeds : tuple of int
        Demo-set seeds; each set is ``make_demos(n=n_demos, seed=s)`` and its LOOCV seed is ``s``.
    conditions : tuple of str
        Conditions of the LOOCV ("nominal" and the stress conditions).
    methods : tuple of str
        Policies; kept in the canonical order of ``POLICY_NAMES`` (online-paper, online-continuous,
        time-aligned, fixed-phase, online-tracker), the order of the records and tables (a method's
        seeds follow its name, so the order changes no draw).
    folds : tuple of int or None
        Held-out demonstrations; None = all ``n_demos``.
    n_demos : int
        Demonstrations per demo set.
    refine : int
        Rounds of importance resampling of the phase (``LoocvConfig.refine``).
    phase_prior_scale : float
        Factor on the phase prior's std (``LoocvConfig.phase_prior_scale``).
    representation : str
        The interaction model's representation (``LoocvConfig.representation``; "task" as the CLI).
    terminal_correction : bool
        The corrections toward the observed cup (``LoocvConfig.terminal_correction``; off as the CLI).
    observation_model : str
        "calibrated" or "hand-set" (``LoocvConfig.observation_model``; "calibrated" as the CLI).
    """

    seeds: tuple[int, ...] = (0,)
    conditions: tuple[str, ...] = ("nominal",)
    methods: tuple[str, ...] = _METHODS
    folds: tuple[int, ...] | None = None
    n_demos: int = 22
    refine: int = 4
    phase_prior_scale: float = 1.0
    representation: str = "task"
    terminal_correction: bool = False
    observation_model: str = "calibrated"

    def __post_init__(self):
        def ints(name, vals):
            out = []
            for v in vals:
                if isinstance(v, bool) or int(v) != v or v < 0:
                    raise InvalidInputError(f"{name} must be integers >= 0, got {v!r}")
                out.append(int(v))
            if not out:
                raise InvalidInputError(f"{name} must not be empty")
            return tuple(sorted(set(out)))

        object.__setattr__(self, "seeds", ints("seeds", self.seeds))
        for c in self.conditions:
            if c not in _CONDITIONS:
                raise UnknownNameError("condition", c, _CONDITIONS)
        for m in self.methods:
            if m not in _METHODS:
                raise UnknownNameError("method", m, _METHODS)
        if not self.conditions or not self.methods:
            raise InvalidInputError("conditions and methods must not be empty")
        object.__setattr__(self, "conditions", tuple(c for c in _CONDITIONS if c in self.conditions))
        object.__setattr__(self, "methods", tuple(m for m in _METHODS if m in self.methods))
        if self.observation_model not in OBSERVATION_MODELS:
            raise UnknownNameError("observation model", self.observation_model, OBSERVATION_MODELS)
        if isinstance(self.n_demos, bool) or int(self.n_demos) != self.n_demos or self.n_demos < 3:
            raise InvalidInputError(f"n_demos must be an integer >= 3, got {self.n_demos!r}")
        object.__setattr__(self, "n_demos", int(self.n_demos))
        if self.folds is not None:
            folds = ints("folds", self.folds)
            bad = [f for f in folds if not 0 <= f < self.n_demos]
            if bad:
                raise InvalidInputError(f"folds must be in [0, {self.n_demos}), got {bad}")
            object.__setattr__(self, "folds", folds)

    @property
    def fold_list(self) -> tuple[int, ...]:
        return tuple(range(self.n_demos)) if self.folds is None else self.folds


@dataclass(frozen=True, order=True)
class Task:
    """One task of the grid: a fold of a demo set under a condition (all methods of the sweep)."""

    seed: int
    condition: str
    fold: int

    @property
    def id(self) -> str:
        return f"seed{self.seed}_{self.condition}_fold{self.fold:02d}"


def tasks_of(config: SweepConfig) -> list[Task]:
    """Every task of the grid, in a fixed order (seed, condition, fold)."""
    return [Task(s, c, f) for s in config.seeds for c in config.conditions for f in config.fold_list]


def _fold_groups(tasks: list[Task]) -> list[tuple[Task, ...]]:
    """``tasks`` grouped by (seed, fold), in the order of their first task: one job per group."""
    groups: dict[tuple[int, int], list[Task]] = {}
    for t in tasks:
        groups.setdefault((t.seed, t.fold), []).append(t)
    return [tuple(g) for g in groups.values()]


# ---------------------------------------------------------------------------------------------
# What runs in a worker (module level, so the process pool and Ray can ship them by reference)

_DEMO_CACHE: dict[str, Any] = {}


def _load_demos(src):
    """A demo set from a path (cached per process) or an already-loaded DemoSet (Ray object)."""
    if not isinstance(src, (str, os.PathLike)):
        return src
    from handover_sim.demos import DemoSet

    key = str(src)
    if key not in _DEMO_CACHE:
        _DEMO_CACHE.clear()  # tasks come grouped by seed: keep one set per worker
        _DEMO_CACHE[key] = DemoSet.load(key)
    return _DEMO_CACHE[key]


def _error_dict(exc: BaseException) -> dict[str, str]:
    return {"type": type(exc).__name__, "message": str(exc),
            "traceback": "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))}


def _failed(exc: BaseException) -> dict[str, Any]:
    return {"status": "failed", "records": [], "loocv_config": None, "model": None, "bytes": None,
            "error": _error_dict(exc), "wall_s": 0.0}


def _task_job(task: Task, demos_src, settings: dict, runner: Callable = fold_records) -> dict[str, Any]:
    """Run one task; never raises (a failure comes back as ``status: failed`` with its error)."""
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        demos = _load_demos(demos_src)
        records, loocv_cfg, *model = runner(demos, task.fold, seed=task.seed, condition=task.condition, **settings)
        out = {"status": "ok", "records": records, "loocv_config": loocv_cfg, "model": model[0] if model else None,
               "error": None}
    except Exception as exc:  # recorded, and the sweep goes on
        out = _failed(exc)
    out["wall_s"], out["cpu_s"] = time.perf_counter() - t0, time.process_time() - c0
    return out


def _group_job(tasks: tuple[Task, ...], demos_src, settings: dict, runner: Callable = fold_records
               ) -> list[dict[str, Any]]:
    """Run the tasks of one (seed, fold), one after the other in this process (so that
    :func:`fold_records` fits the fold's model once); their results in order. The first task's
    times include the fit."""
    return [_task_job(t, demos_src, settings, runner) for t in tasks]


def _demo_job(n: int, seed: int) -> dict[str, Any]:
    """Make one demo set; returns the bytes of its .npz file (or the error)."""
    import tempfile

    from handover_sim.demos import make_demos

    t0 = time.perf_counter()
    try:
        with tempfile.TemporaryDirectory() as d:
            path = Path(d) / "demos.npz"
            make_demos(n=n, seed=seed, progress=False).save(path)
            data = path.read_bytes()
        return {"status": "ok", "bytes": data, "error": None, "wall_s": time.perf_counter() - t0}
    except Exception as exc:
        return {"status": "failed", "bytes": None, "error": _error_dict(exc), "wall_s": time.perf_counter() - t0}


# ---------------------------------------------------------------------------------------------
# Executors: each maps a function over argument tuples and yields (key, result) as they finish


class _ProcessExecutor:
    name = "process"

    def __init__(self, workers: int):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        self.workers = workers
        from handover_sim.experiments.handover.loocv import init_worker

        self._pool = ProcessPoolExecutor(max_workers=workers, mp_context=mp.get_context("spawn"),
                                         initializer=init_worker)

    def demo_source(self, path: Path):
        return str(path)  # a shared folder: each worker loads the set once

    def imap(self, fn, jobs: list[tuple[Any, tuple]]) -> Iterator[tuple[Any, Any]]:
        from concurrent.futures import as_completed

        futures = {self._pool.submit(fn, *args): key for key, args in jobs}
        for fut in as_completed(futures):
            exc = fut.exception()  # a worker that died (the job itself never raises)
            yield futures[fut], (_failed(exc) if exc is not None else fut.result())

    def close(self):
        self._pool.shutdown(wait=True, cancel_futures=True)


def _one_cpu_job(fn, *args):
    """``fn(*args)`` in a Ray worker, which holds one CPU: the ProMP core's threads off first, as
    the process pool's initializer does (`loocv.init_worker`; the results are the same either way)."""
    from handover_sim.experiments.handover.loocv import init_worker

    init_worker()
    return fn(*args)


class _RayExecutor:
    name = "ray"

    def __init__(self, workers: int):
        try:
            import ray
        except ImportError as exc:
            raise InvalidInputError(
                'executor "ray" needs Ray: pip install "handover_sim[ray]" (got: ray is not installed)') from exc
        self._ray = ray
        self._owns = not ray.is_initialized()
        if self._owns:
            if os.environ.get("RAY_ADDRESS"):
                ray.init(address=os.environ["RAY_ADDRESS"], log_to_driver=False)
            else:
                ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        self.workers = int(ray.cluster_resources().get("CPU", workers))
        self._job = None  # the remote function that runs every job (`_one_cpu_job`), made on first use

    def demo_source(self, path: Path):
        from handover_sim.demos import DemoSet

        return self._ray.put(DemoSet.load(path))  # the object store: one copy per node

    def imap(self, fn, jobs: list[tuple[Any, tuple]]) -> Iterator[tuple[Any, Any]]:
        ray = self._ray
        if self._job is None:
            self._job = ray.remote(num_cpus=1, max_retries=0)(_one_cpu_job)
        pending = {self._job.remote(fn, *args): key for key, args in jobs}
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                key = pending.pop(ref)
                try:
                    yield key, ray.get(ref)
                except ray.exceptions.RayError as exc:  # a worker that died, a lost node
                    yield key, _failed(exc)

    def close(self):
        if self._owns:
            self._ray.shutdown()


def _make_executor(name: str, workers: int):
    if name == "process":
        return _ProcessExecutor(workers)
    if name == "ray":
        return _RayExecutor(workers)
    raise UnknownNameError("executor", name, EXECUTORS)


# ---------------------------------------------------------------------------------------------


def _write_json(path: Path, obj: Any) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(obj, indent=1, sort_keys=True))


def _settings(config: SweepConfig) -> dict[str, Any]:
    return {"methods": config.methods, "refine": config.refine, "phase_prior_scale": config.phase_prior_scale,
            "representation": config.representation, "terminal_correction": config.terminal_correction,
            "observation_model": config.observation_model}


def _task_fingerprint(config: SweepConfig) -> dict[str, Any]:
    """What a finished task file must match to be reused by a sweep with ``config``."""
    return {"n_demos": config.n_demos, **{k: list(v) if isinstance(v, tuple) else v
                                          for k, v in _settings(config).items()}}


def _finished(path: Path, fingerprint: dict) -> dict | None:
    """The task file at ``path`` if it exists and finished ok with these settings, else None."""
    if not path.exists():
        return None
    try:
        rec = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None  # atomic writes leave no partial file; anything unreadable is redone
    made_with = dict(rec.get("settings") or {})
    made_with.setdefault("observation_model", "hand-set")  # files from before the setting were hand-set
    if made_with != fingerprint:
        raise SweepConfigMismatchError(
            f"{path} was made with {rec.get('settings')}, this sweep asks for {fingerprint}; "
            "use another --out folder")
    return rec if rec.get("status") == "ok" else None


@dataclass
class _Progress:
    total: int
    enabled: bool
    failed: int = 0
    bar: Any = field(default=None)

    def __post_init__(self):
        from tqdm import tqdm

        self.bar = tqdm(total=self.total, desc="sweep", unit="task", disable=not self.enabled)

    def update(self, ok: bool):
        self.failed += not ok
        self.bar.set_postfix(failed=self.failed, refresh=False)
        self.bar.update(1)

    def close(self):
        self.bar.close()


def run_sweep(config: SweepConfig, out_dir: str | os.PathLike, *, executor: str = "process",
              workers: int | None = None, progress: bool = True,
              runner: Callable = fold_records) -> dict[str, Any]:
    """Run (or resume) the sweep ``config`` into ``out_dir`` and write its summary.

    Parameters
    ----------
    config : SweepConfig
        The grid and the evaluation settings.
    out_dir : path-like
        The sweep folder (see the module docstring); reused on a rerun.
    executor : {"process", "ray"}
        A local process pool, or Ray (``RAY_ADDRESS`` if set, else a local Ray with ``workers`` CPUs).
    workers : int, optional
        Processes of the pool / CPUs of a local Ray (default: the CPU count).
    progress : bool
        Show a progress bar (tasks done, failed, ETA).
    runner : callable
        The fold runner, with the signature of :func:`fold_records` (a module-level function, so
        that it can be sent to a worker).

    Returns
    -------
    dict
        The summary (as written to ``summary.json``).
    """
    from handover_sim.experiments import sweep_report

    if executor not in EXECUTORS:
        raise UnknownNameError("executor", executor, EXECUTORS)
    if workers is not None and (isinstance(workers, bool) or int(workers) < 1):
        raise InvalidInputError(f"workers must be a positive integer, got {workers!r}")
    out = Path(out_dir)
    (out / "tasks").mkdir(parents=True, exist_ok=True)
    (out / "demos").mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    for sub in ("tasks", "demos"):  # temporary files of writes that a killed run left behind
        for tmp in (out / sub).glob(".*"):
            tmp.unlink(missing_ok=True)
    fingerprint = _task_fingerprint(config)
    tasks = tasks_of(config)
    results: dict[Task, dict] = {}
    for t in tasks:
        rec = _finished(out / "tasks" / f"{t.id}.json", fingerprint)
        if rec is not None:
            results[t] = rec
    todo = [t for t in tasks if t not in results]
    if progress and results:
        print(f"sweep: {len(results)} of {len(tasks)} tasks already finished in {out}, {len(todo)} to run")

    workers = int(workers or os.cpu_count() or 1)
    ex = None
    demo_wall, task_wall, start_wall = 0.0, 0.0, 0.0
    try:
        if todo:
            t0 = time.perf_counter()
            ex = _make_executor(executor, workers)
            start_wall = time.perf_counter() - t0
            demo_paths = {s: out / "demos" / f"seed_{s}.npz" for s in sorted({t.seed for t in todo})}
            missing = [s for s, p in demo_paths.items() if not _demo_file_ok(p, config.n_demos, s)]
            demo_errors: dict[int, dict] = {}
            t0 = time.perf_counter()
            if missing:
                if progress:
                    print(f"sweep: making {len(missing)} demo set(s) of {config.n_demos}: seeds {missing}")
                for s, r in ex.imap(_demo_job, [(s, (config.n_demos, s)) for s in missing]):
                    if r["status"] == "ok":
                        with atomic_path(demo_paths[s]) as tmp:
                            tmp.write_bytes(r["bytes"])
                    else:
                        demo_errors[s] = r["error"]
            demo_wall = time.perf_counter() - t0
            sources = {s: ex.demo_source(p) for s, p in demo_paths.items() if s not in demo_errors}
            bar = _Progress(len(todo), progress)
            for t in todo:  # tasks of a seed whose demo set could not be made fail with its error
                if t.seed in demo_errors:
                    results[t] = _record(t, {**_failed(RuntimeError()), "error": demo_errors[t.seed]},
                                         fingerprint)
                    _write_json(out / "tasks" / f"{t.id}.json", results[t])
                    bar.update(False)
            jobs = [(group, (group, sources[group[0].seed], _settings(config), runner))
                    for group in _fold_groups([t for t in todo if t.seed in sources])]
            t0 = time.perf_counter()
            for group, rs in ex.imap(_group_job, jobs):
                if isinstance(rs, dict):  # the worker died: every task of the job failed with it
                    rs = [rs] * len(group)
                for t, r in zip(group, rs):
                    results[t] = _record(t, r, fingerprint)
                    _write_json(out / "tasks" / f"{t.id}.json", results[t])
                    bar.update(r["status"] == "ok")
            task_wall = time.perf_counter() - t0
            bar.close()
    finally:
        if ex is not None:
            ex.close()

    summary = sweep_report.summarize(config, [results[t] for t in tasks])
    sweep_report.write_summary(summary, out)
    n_run = len(todo)
    episodes_run = sum(len(results[t]["records"]) for t in todo)
    run_info = {
        "executor": executor, "workers": workers if ex is None else ex.workers,
        "tasks": len(tasks), "tasks_run": n_run, "tasks_skipped": len(tasks) - n_run,
        "episodes_run": episodes_run, "executor_start_s": start_wall, "demo_sets_made_s": demo_wall, "tasks_wall_s": task_wall,
        "total_wall_s": time.perf_counter() - t_start,
        # per episode: the worker's CPU time (robust to a busy machine), the worker's wall time,
        # and the sweep's wall time (with the parallelism)
        "task_cpu_s_per_episode": _per(sum(results[t].get("cpu_s", 0.0) for t in todo), episodes_run),
        "task_wall_s_per_episode": _per(sum(results[t]["wall_s"] for t in todo), episodes_run),
        "sweep_wall_s_per_episode": _per(task_wall, episodes_run),
    }
    _write_json(out / "sweep_run.json", run_info)
    if progress:
        print(sweep_report.format_table(summary))
        print(f"sweep: {n_run} tasks run ({summary['n_failed_tasks']} failed in all), "
              f"{len(tasks) - n_run} reused; wall {run_info['total_wall_s']:.1f} s "
              f"(demo sets {demo_wall:.1f} s, tasks {task_wall:.1f} s) with {executor} x {run_info['workers']}")
    return summary


def _per(x: float, n: int) -> float | None:
    return x / n if n else None


def _record(t: Task, r: dict, fingerprint: dict) -> dict:
    return {"schema": TASK_SCHEMA, "task": {"id": t.id, "seed": t.seed, "condition": t.condition, "fold": t.fold},
            "settings": fingerprint, **{k: v for k, v in r.items() if k != "bytes"}}


def _demo_file_ok(path: Path, n: int, seed: int) -> bool:
    """A demo set already in the sweep folder is reused if it loads and its provenance is this code's
    for (n, seed): the same n, seed, generator version and scene version (as `ensure_demos`). A set
    made otherwise means the folder's results came from other demonstrations: refused."""
    if not path.exists():
        return False
    from handover_sim.demos import GENERATOR_VERSION, DemoSet
    from handover_sim.sim import teacher
    from handover_sim.sim.scene import HandoverScene

    try:
        ds = DemoSet.load(path)
    except HandoverSimError:
        return False
    want = {"n": n, "seed": seed, "generator_version": GENERATOR_VERSION,
            "scene_version": teacher.scene_version(HandoverScene())}
    have = ds.provenance
    diff = [f"{k} {have.get(k)!r} (this sweep needs {v!r})" for k, v in want.items() if have.get(k) != v]
    if diff:
        raise SweepConfigMismatchError(f"{path} holds a demo set made with " + ", ".join(diff)
                                       + "; use another --out folder")
    return True

