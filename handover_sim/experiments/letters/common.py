"""Helpers shared by the letter studies: seeds, argument checks, JSON, progress bars, statistics.

Every study derives its child seeds with :func:`seeds`, validates its percentages with
:func:`check_percents` / :func:`check_common` / :func:`check_subset`, writes its results file with
:func:`write_json` (atomic, non-finite floats as null) and reduces its (n_tests, n_percents) RMS arrays
with :func:`mean_std` and :func:`stats_at`.
"""

from __future__ import annotations

import dataclasses
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim._io import atomic_path
from handover_sim._rng import check_random_state
from handover_sim.errors import InvalidInputError

__all__ = ["SCHEMA_VERSION", "RMS_DEFINITION", "ALL_PERCENTS", "as_rng", "seeds", "check_percents",
           "check_common", "check_subset", "jsonable", "write_json", "n_rows", "progress_bar", "mean_std",
           "stats_at", "TrainTestSplit"]

SCHEMA_VERSION = 1


def as_rng(rng: int | np.random.Generator | None) -> np.random.Generator:
    """A Generator from an int seed >= 0, None (fresh entropy) or a Generator (returned as is):
    `handover_sim._rng.check_random_state`."""
    return check_random_state(rng)


class TrainTestSplit:
    """The train / test views of a generated set (letters, putts): a mixin for frozen dataclasses
    with ``trajectories`` (list of K arrays (T_i, D)), ``train_idx`` and ``test_idx``."""

    trajectories: list[np.ndarray]
    train_idx: np.ndarray
    test_idx: np.ndarray

    @property
    def lengths(self) -> np.ndarray:
        """(K,) rows of every trajectory."""
        return np.array([len(y) for y in self.trajectories])

    def train(self) -> list[np.ndarray]:
        """Copies of the noisy training trajectories, list of (T_i, D)."""
        return [self.trajectories[i].copy() for i in self.train_idx]

    def test(self) -> list[np.ndarray]:
        """Copies of the noisy test trajectories, list of (T_i, D)."""
        return [self.trajectories[i].copy() for i in self.test_idx]


ALL_PERCENTS = tuple(range(1, 101))


def check_percents(name: str, ps: Sequence[float]) -> None:
    """Raise InvalidInputError unless ``ps`` is a non-empty sequence of percentages in (0, 100]."""
    if len(ps) == 0 or any(not (0 < p <= 100) for p in ps):
        raise InvalidInputError(f"{name} must be a non-empty sequence of percentages in (0, 100], got {ps}")


def check_common(cfg: Any) -> None:
    """Checks shared by the study configs: basis and sample counts, percents, example indices."""
    if cfg.n_basis < 2 or cfg.n_samples < 1:
        raise InvalidInputError(f"need n_basis >= 2 and n_samples >= 1, got {cfg.n_basis}, {cfg.n_samples}")
    check_percents("percents", cfg.percents)
    n_test = cfg.data.n_trajectories - cfg.data.n_train
    ex = getattr(cfg, "example_test", 0)
    if not 0 <= ex < n_test:
        raise InvalidInputError(f"example_test must be in [0, {n_test}), got {ex}")
    ex = getattr(cfg, "example_train", 0)
    if not 0 <= ex < cfg.data.n_train:
        raise InvalidInputError(f"example_train must be in [0, {cfg.data.n_train}), got {ex}")


def check_subset(cfg: Any, name: str) -> None:
    """Raise InvalidInputError unless ``cfg.<name>`` is a valid subset of ``cfg.percents``."""
    sub = getattr(cfg, name)
    check_percents(name, sub)
    missing = [p for p in sub if p not in cfg.percents]
    if missing:
        raise InvalidInputError(f"{name} must be among percents; {missing} are not")


def seeds(rng: int | np.random.Generator | None, n: int) -> list[int]:
    """n independent integer seeds derived from ``rng`` (deterministic for an int seed)."""
    if isinstance(rng, np.random.Generator):
        return [int(s) for s in rng.integers(0, 2**63 - 1, size=n)]
    if rng is not None and not isinstance(rng, (int, np.integer)):
        raise InvalidInputError(f"rng must be an int seed or a numpy.random.Generator, got {type(rng).__name__}")
    if rng is not None and rng < 0:
        raise InvalidInputError(f"rng seed must be an int >= 0, got {int(rng)}")
    return [int(s) for s in np.random.SeedSequence(rng).generate_state(n, dtype=np.uint64) >> np.uint64(1)]


def jsonable(x: Any) -> Any:
    """JSON-ready copy: dataclasses as dicts, arrays as lists, numpy scalars as Python, non-finite as None."""
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return jsonable(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: Path, obj: dict[str, Any]) -> Path:
    """Write ``obj`` as JSON atomically (non-finite floats become null)."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(jsonable(obj), f, indent=1, allow_nan=False)
        f.write("\n")
    return path


def n_rows(percent: float, T: int) -> int:
    """Rows observed at ``percent`` of a T-row trajectory: round(percent / 100 * T), at least 1."""
    return int(min(T, max(1, round(percent / 100.0 * T))))


def progress_bar(total: int, desc: str, enabled: bool):
    """A tqdm bar (disabled unless ``enabled``)."""
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=True, dynamic_ncols=True)


def mean_std(a: np.ndarray) -> tuple[list[float], list[float]]:
    """Mean and (population) std over axis 0, NaNs ignored."""
    return np.nanmean(a, axis=0).tolist(), np.nanstd(a, axis=0).tolist()


def stats_at(percents: Sequence[float], values: np.ndarray, wanted: Sequence[float]) -> dict[str, Any]:
    """{percent: {"mean", "std"}} of a (n_tests, n_percents) array at the wanted percents."""
    idx = {p: i for i, p in enumerate(percents)}
    return {f"{p:g}": {"mean": float(np.nanmean(values[:, idx[p]])), "std": float(np.nanstd(values[:, idx[p]]))}
            for p in wanted}


RMS_DEFINITION = (
    "rms = sqrt(mean_k ||mean_pred[k] - y_true[k]||^2): Euclidean 2-D error in letter units, the "
    "prediction mean evaluated on the true time grid of the test trajectory (horizon = its length T, "
    "rows k = 0..T-1) against the noise-free ground truth, over the whole trajectory (observed and "
    "unobserved rows). rms_unobserved: the same over the unobserved rows m..T-1 only (null at 100%). "
    "The observed rows at p percent are m = max(1, round(p/100 * T)); observations carry the data's "
    "noise. Statistics over test trajectories: mean and population std.")

