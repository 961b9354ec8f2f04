"""The paper's letter experiments (Ewerton et al., IROS 2015, Sec. IV-A.1, IV-B and IV-C).

Artificially generated 2-D trajectories of the letter "a" (Fig. 2) are used to evaluate

* **IV-A.1 online phase estimation** (:func:`run_phase_estimation`): a ProMP trained by least squares
  with the phase parameter of eq. (1) predicts each test trajectory after observing 1 %, 2 %, ...,
  100 % of it (Fig. 3, 4, 5);
* **IV-B missing data** (:func:`run_missing_data`): a random run of 180 steps is removed from every
  training trajectory; a ProMP trained by EM (eq. 7-10) is compared with one trained by linear
  regression (Fig. 8, 9, 10);
* **IV-C phase parameters** (:func:`run_phase_params`): on data whose speed changes within the
  movement, a model with two phase parameters (eq. 11-18) is compared with a one-parameter model
  after 30 % observed (Fig. 11, RMS mean +- std).

The data generators here evaluate their own normalized Gaussian basis (they must not depend on the
learner they test); the learning and prediction use only the public API of :mod:`handover_sim.promp`.

Units and conventions
---------------------
* Positions are in *letter units* (the letter's bowl is about 1 unit across); time in seconds with a
  sampling step ``dt = 0.01 s``, so the paper's durations of 355-1129 steps are 3.54-11.28 s.
* A trajectory of ``T`` rows has row ``k`` at time ``k * dt``; its phase runs ``z_k = k / (T - 1)`` from
  0 to 1, so its phase parameter (eq. 1, Z = 1) is ``alpha = 1 / ((T - 1) dt)`` in 1/s.
* **RMS error** (Fig. 5, 10, IV-C): the prediction mean is evaluated on the *true* time grid of the
  test trajectory (``horizon = T``, rows ``k = 0 .. T-1``), and compared with the noise-free ground
  truth over the *whole* trajectory (observed and unobserved part alike)::

      rms = sqrt( mean_k || mean_pred[k] - y_true[k] ||^2 )      (Euclidean 2-D distance, letter units)

  The JSON files also give ``rms_unobserved``, the same quantity over the unobserved rows only.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim._io import atomic_path
from handover_sim.errors import InvalidInputError

__all__ = [
    "LetterDataConfig",
    "TwoPhaseDataConfig",
    "LetterSet",
    "PhaseEstimationConfig",
    "MissingDataConfig",
    "PhaseParamsConfig",
    "letter_template",
    "make_letters",
    "make_two_phase_letters",
    "two_phase_profile",
    "remove_random_run",
    "rms_error",
    "phase_entropy",
    "run_phase_estimation",
    "run_missing_data",
    "run_phase_params",
    "run_letters",
    "quick_configs",
    "format_summary",
    "RMS_DEFINITION",
    "SCHEMA_VERSION",
]

SCHEMA_VERSION = 1


# ---------------------------------------------------------------------------------------------------
# The generator's own basis (independent of handover_sim.promp)
# ---------------------------------------------------------------------------------------------------
def _gen_basis(z: np.ndarray, n_basis: int) -> np.ndarray:
    """Normalized Gaussian basis of the *generator* (not the learner's).

    Parameters
    ----------
    z : (T,) phase values in [0, 1].
    n_basis : number of basis functions N.

    Returns
    -------
    (T, N) array whose rows sum to 1; centres evenly spaced on [0, 1], width = centre spacing.
    """
    c = np.linspace(0.0, 1.0, n_basis)
    h = 1.0 / (n_basis - 1)
    g = np.exp(-0.5 * ((z[:, None] - c[None, :]) / h) ** 2)
    return g / g.sum(axis=1, keepdims=True)


def _template_polyline(n: int = 2000) -> np.ndarray:
    """A hand-drawn letter "a" as a dense polyline, (n, 2), parametrised by arc length.

    The pen starts at the upper right of the bowl, draws the bowl counter-clockwise, rises to the top
    of the stem, draws the stem down and ends with a small hook to the right.
    """
    pieces = []
    th = np.linspace(np.deg2rad(35.0), np.deg2rad(370.0), 400)  # bowl, counter-clockwise
    pieces.append(np.c_[0.5 * np.cos(th), 0.5 * np.sin(th)])
    end = pieces[-1][-1]
    top = np.array([0.5, 0.55])
    pieces.append(np.linspace(end, top, 60)[1:])  # up to the top of the stem
    bottom = np.array([0.5, -0.4])
    pieces.append(np.linspace(top, bottom, 120)[1:])  # the stem
    ph = np.linspace(np.pi, 1.75 * np.pi, 40)[1:]  # the hook
    pieces.append(np.c_[0.65 + 0.15 * np.cos(ph), -0.4 + 0.15 * np.sin(ph)])
    pts = np.concatenate(pieces)
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    u = np.linspace(0.0, s[-1], n)
    return np.c_[np.interp(u, s, pts[:, 0]), np.interp(u, s, pts[:, 1])]


def letter_template(n_basis: int = 20) -> np.ndarray:
    """Mean weights of the letter "a" for the generator's basis.

    Parameters
    ----------
    n_basis : number of basis functions N per coordinate.

    Returns
    -------
    (2 * N,) weights, x block then y block, least-squares fit of the template polyline.
    """
    if n_basis < 4:
        raise InvalidInputError(f"n_basis must be >= 4 for a letter, got {n_basis}")
    pts = _template_polyline()
    z = np.linspace(0.0, 1.0, len(pts))
    B = _gen_basis(z, n_basis)
    w, *_ = np.linalg.lstsq(B, pts, rcond=None)  # (N, 2)
    return np.concatenate([w[:, 0], w[:, 1]])


# ---------------------------------------------------------------------------------------------------
# Data sets
# ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class LetterDataConfig:
    """The letter-"a" data set of Sec. IV-A.1 (Fig. 2).

    Weights w ~ N(mu_a, Sigma) with mu_a the "a" template and Sigma the sum of a scale mode (about the
    letter centre, common and per-axis), a translation mode and a smooth shape mode; the phase
    parameter alpha ~ N(alpha_mean, alpha_std^2), truncated to the duration range by rejection.

    Attributes
    ----------
    n_trajectories : total number K of trajectories (train + test).
    n_train : how many of them are, at random, training trajectories; the rest are test.
    n_basis : generator basis functions per coordinate (the paper: 20).
    dt : sampling step, s.
    min_steps, max_steps : duration range in steps (rows), the paper's 355 and 1129.
    alpha_mean, alpha_std : phase-parameter distribution, 1/s. The defaults put the range at about
        +-2.1 standard deviations.
    scale_std : std of the common relative scale.
    aspect_std : std of the per-axis relative scale.
    shift_std : std of the translation, letter units.
    shape_std, shape_corr : std (letter units) and correlation length (in basis functions) of the smooth
        per-weight shape perturbation.
    noise_std : white observation noise on the trajectories, letter units (the ground truth stays
        noise free).
    """

    n_trajectories: int = 40
    n_train: int = 20
    n_basis: int = 20
    dt: float = 0.01
    min_steps: int = 355
    max_steps: int = 1129
    alpha_mean: float = 0.185
    alpha_std: float = 0.05
    scale_std: float = 0.12
    aspect_std: float = 0.06
    shift_std: float = 0.03
    shape_std: float = 0.035
    shape_corr: float = 2.0
    noise_std: float = 0.005

    def __post_init__(self) -> None:
        if self.n_trajectories < 4 or not 2 <= self.n_train <= self.n_trajectories - 1:
            raise InvalidInputError(
                f"need n_trajectories >= 4 and 2 <= n_train < n_trajectories, got "
                f"n_trajectories={self.n_trajectories}, n_train={self.n_train}")
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise InvalidInputError(f"dt must be a positive finite number of seconds, got {self.dt}")
        if not 3 <= self.min_steps < self.max_steps:
            raise InvalidInputError(
                f"need 3 <= min_steps < max_steps, got {self.min_steps}, {self.max_steps}")
        for name in ("alpha_std", "scale_std", "aspect_std", "shift_std", "shape_std", "noise_std"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise InvalidInputError(f"{name} must be finite and >= 0, got {v}")
        if not self.alpha_mean > 0:
            raise InvalidInputError(f"alpha_mean must be > 0 (1/s), got {self.alpha_mean}")


@dataclass(frozen=True)
class TwoPhaseDataConfig:
    """Letters whose speed changes within the movement (Sec. IV-C): start slow and end fast, or the
    reverse.

    The phase velocity blends two rates with a logistic switch at ``t_switch`` (a normalized pair of
    Gaussians in time is exactly such a logistic, so this is eq. 11 with two parameters)::

        zdot(t) = a1 (1 - s(t)) + a2 s(t),   s(t) = 1 / (1 + exp(-(t - t_switch) / switch_width))

    Euler-integrated from z(0) = 0 until z reaches 1. The rates are
    ``a1 = r (1 + c + d)``, ``a2 = r (1 + c - d)`` with ``c ~ N(0, common_std^2)`` (overall speed) and
    ``d ~ N(0, diff_std^2)`` (slow-fast vs fast-slow), so a1 and a2 are strongly anti-correlated and
    the start of a movement tells how fast its end will be -- which one phase parameter cannot express.

    Attributes
    ----------
    letters : shape distribution, sizes and noise (its alpha fields are not used).
    rate : mean phase velocity r, 1/s.
    common_std, diff_std : relative std of the common and differential speed modes.
    min_rate_ratio : rates below ``min_rate_ratio * r`` are rejected (movements must progress).
    t_switch, switch_width : time and width of the speed switch, s.
    """

    letters: LetterDataConfig = field(default_factory=LetterDataConfig)
    rate: float = 0.2
    common_std: float = 0.06
    diff_std: float = 0.35
    min_rate_ratio: float = 0.3
    t_switch: float = 2.5
    switch_width: float = 0.6

    def __post_init__(self) -> None:
        for name in ("rate", "switch_width", "t_switch"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise InvalidInputError(f"{name} must be a positive finite number, got {v}")
        for name in ("common_std", "diff_std"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise InvalidInputError(f"{name} must be finite and >= 0, got {v}")
        if not 0 < self.min_rate_ratio < 1:
            raise InvalidInputError(f"min_rate_ratio must be in (0, 1), got {self.min_rate_ratio}")


@dataclass(frozen=True)
class LetterSet:
    """A generated set of letters, split into train and test.

    Attributes
    ----------
    trajectories : list of K arrays (T_i, 2), noisy observations (what a learner sees).
    truth : list of K arrays (T_i, 2), the noise-free trajectories (ground truth for RMS).
    phases : list of K arrays (T_i,), the true phase z_k of every row.
    weights : (K, 2N) generator weights, x block then y block.
    alphas : (K, P) true phase parameters, 1/s: P = 1 (eq. 1, alpha = 1/((T_i - 1) dt)) or the two
        rates (a1, a2) of :class:`TwoPhaseDataConfig`.
    train_idx, test_idx : index arrays into the K trajectories.
    dt : sampling step, s.
    """

    trajectories: list[np.ndarray]
    truth: list[np.ndarray]
    phases: list[np.ndarray]
    weights: np.ndarray
    alphas: np.ndarray
    train_idx: np.ndarray
    test_idx: np.ndarray
    dt: float

    @property
    def lengths(self) -> np.ndarray:
        """(K,) number of rows of every trajectory."""
        return np.array([len(y) for y in self.trajectories])

    def train(self) -> list[np.ndarray]:
        """Copies of the noisy training trajectories, list of (T_i, 2)."""
        return [self.trajectories[i].copy() for i in self.train_idx]

    def test(self) -> list[np.ndarray]:
        """Copies of the noisy test trajectories, list of (T_i, 2)."""
        return [self.trajectories[i].copy() for i in self.test_idx]

    def summary(self) -> dict[str, Any]:
        """JSON-ready description: lengths of train and test trajectories and alpha ranges."""
        L = self.lengths
        return {
            "n_train": int(len(self.train_idx)),
            "n_test": int(len(self.test_idx)),
            "dt": self.dt,
            "train_steps": L[self.train_idx].tolist(),
            "test_steps": L[self.test_idx].tolist(),
            "min_steps": int(L.min()),
            "max_steps": int(L.max()),
            "alphas_train": self.alphas[self.train_idx].tolist(),
            "alphas_test": self.alphas[self.test_idx].tolist(),
        }


def _as_rng(rng: int | np.random.Generator | None) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise InvalidInputError(f"rng must be an int seed or a numpy.random.Generator, got {type(rng).__name__}")


def _sample_weights(cfg: LetterDataConfig, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, 2N) letter weights: w = mu_a + scale/aspect modes + translation + smooth shape noise.

    Each mode is linear in a Gaussian variable, so w is exactly Gaussian (the paper's assumption).
    """
    N = cfg.n_basis
    mu = letter_template(N)
    mx, my = mu[:N], mu[N:]
    cx, cy = mx.mean(), my.mean()
    idx = np.arange(N)
    K = np.exp(-0.5 * ((idx[:, None] - idx[None, :]) / cfg.shape_corr) ** 2)
    Lk = np.linalg.cholesky(K + 1e-9 * np.eye(N))
    out = np.empty((n, 2 * N))
    for i in range(n):
        s, ax, ay, tx, ty = rng.standard_normal(5)
        sx = cfg.scale_std * s + cfg.aspect_std * ax
        sy = cfg.scale_std * s + cfg.aspect_std * ay
        shape = cfg.shape_std * (Lk @ rng.standard_normal((N, 2)))
        out[i, :N] = mx + sx * (mx - cx) + cfg.shift_std * tx + shape[:, 0]
        out[i, N:] = my + sy * (my - cy) + cfg.shift_std * ty + shape[:, 1]
    return out


def _split(cfg: LetterDataConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    perm = rng.permutation(cfg.n_trajectories)
    return np.sort(perm[: cfg.n_train]), np.sort(perm[cfg.n_train:])


def _render(w: np.ndarray, z: np.ndarray, n_basis: int) -> np.ndarray:
    B = _gen_basis(z, n_basis)
    return np.c_[B @ w[:n_basis], B @ w[n_basis:]]


def make_letters(config: LetterDataConfig | None = None, *, rng: int | np.random.Generator | None = 0
                 ) -> LetterSet:
    """Generate the letter-"a" data set of Sec. IV-A.1 (Fig. 2) with one phase parameter each.

    Parameters
    ----------
    config : the distribution; default :class:`LetterDataConfig()` (40 letters, 20 train, 20 test).
    rng : int seed or Generator. Same seed, same data, bit for bit.

    Returns
    -------
    LetterSet with alphas of shape (K, 1), alpha_i = 1 / ((T_i - 1) dt) (eq. 1).
    """
    cfg = config or LetterDataConfig()
    g = _as_rng(rng)
    K, N = cfg.n_trajectories, cfg.n_basis
    W = _sample_weights(cfg, K, g)
    lo, hi = 1.0 / ((cfg.max_steps - 1) * cfg.dt), 1.0 / ((cfg.min_steps - 1) * cfg.dt)
    lengths = np.empty(K, dtype=int)
    for i in range(K):
        for _ in range(10_000):
            a = cfg.alpha_mean + cfg.alpha_std * g.standard_normal()
            if lo <= a <= hi:
                break
        else:
            raise InvalidInputError(
                f"alpha ~ N({cfg.alpha_mean}, {cfg.alpha_std}^2) almost never falls in the duration "
                f"range [{lo:.4g}, {hi:.4g}] 1/s")
        lengths[i] = int(np.clip(round(1.0 / (a * cfg.dt)) + 1, cfg.min_steps, cfg.max_steps))
    traj, truth, phases = [], [], []
    for i in range(K):
        z = np.linspace(0.0, 1.0, lengths[i])
        y = _render(W[i], z, N)
        truth.append(y)
        traj.append(y + cfg.noise_std * g.standard_normal(y.shape))
        phases.append(z)
    alphas = (1.0 / ((lengths - 1) * cfg.dt))[:, None]
    tr, te = _split(cfg, g)
    return LetterSet(traj, truth, phases, W, alphas, tr, te, cfg.dt)


def two_phase_profile(a1: float, a2: float, config: TwoPhaseDataConfig, max_steps: int = 100_000
                      ) -> np.ndarray:
    """Phase z_k of a two-rate movement (eq. 11 with a logistic switch), Euler-integrated.

    Parameters
    ----------
    a1, a2 : rates before and after the switch, 1/s (> 0).
    config : switch time and width, and dt (``config.letters.dt``).
    max_steps : safety bound on the number of rows.

    Returns
    -------
    (T,) phase values, z_0 = 0, increasing, the last one exactly 1 (clipped).
    """
    if not (a1 > 0 and a2 > 0):
        raise InvalidInputError(f"rates must be > 0, got a1={a1}, a2={a2}")
    dt = config.letters.dt
    zs = [0.0]
    z, k = 0.0, 0
    while z < 1.0:
        t = k * dt
        s = 1.0 / (1.0 + math.exp(-(t - config.t_switch) / config.switch_width))
        z = z + dt * (a1 * (1.0 - s) + a2 * s)  # eq. (11), Euler step
        k += 1
        zs.append(min(z, 1.0))
        if k > max_steps:
            raise InvalidInputError(f"phase did not reach 1 within {max_steps} steps (a1={a1}, a2={a2})")
    return np.asarray(zs)


def make_two_phase_letters(config: TwoPhaseDataConfig | None = None, *,
                           rng: int | np.random.Generator | None = 0) -> LetterSet:
    """Generate letters "a" that start slow and end fast, or the reverse (Sec. IV-C).

    Parameters
    ----------
    config : the distribution; default :class:`TwoPhaseDataConfig()`.
    rng : int seed or Generator. Same seed, same data, bit for bit.

    Returns
    -------
    LetterSet with alphas of shape (K, 2): the true rates (a1, a2) in 1/s.
    """
    cfg = config or TwoPhaseDataConfig()
    lc = cfg.letters
    g = _as_rng(rng)
    K, N = lc.n_trajectories, lc.n_basis
    W = _sample_weights(lc, K, g)
    rates = np.empty((K, 2))
    for i in range(K):
        for _ in range(10_000):
            c, d = g.standard_normal(2) * (cfg.common_std, cfg.diff_std)
            a = cfg.rate * np.array([1 + c + d, 1 + c - d])
            if a.min() >= cfg.min_rate_ratio * cfg.rate:
                break
        else:
            raise InvalidInputError("two-phase rates almost never above min_rate_ratio * rate")
        rates[i] = a
    traj, truth, phases = [], [], []
    for i in range(K):
        z = two_phase_profile(rates[i, 0], rates[i, 1], cfg)
        y = _render(W[i], z, N)
        truth.append(y)
        traj.append(y + lc.noise_std * g.standard_normal(y.shape))
        phases.append(z)
    tr, te = _split(lc, g)
    return LetterSet(traj, truth, phases, W, rates, tr, te, lc.dt)


def remove_random_run(y: np.ndarray, n_missing: int, *, rng: int | np.random.Generator | None = 0
                      ) -> tuple[np.ndarray, int]:
    """Copy of a trajectory with a random run of ``n_missing`` consecutive rows set to NaN (Sec. IV-B).

    Parameters
    ----------
    y : (T, D) trajectory (not modified).
    n_missing : length of the run; must be < T - 1 so that something remains on both ends' side.
    rng : int seed or Generator.

    Returns
    -------
    gapped : (T, D) copy with rows start .. start + n_missing - 1 NaN.
    start : first missing row; the run lies strictly inside the trajectory (row 0 and row T-1 observed).
    """
    y = np.asarray(y, dtype=float)
    if y.ndim != 2:
        from handover_sim.errors import ShapeError
        raise ShapeError(f"expected a (T, D) trajectory, got shape {y.shape}")
    T = len(y)
    if not 0 <= n_missing <= T - 2:
        raise InvalidInputError(f"n_missing must be in [0, T - 2] = [0, {T - 2}], got {n_missing}")
    g = _as_rng(rng)
    start = int(g.integers(1, T - n_missing))  # 1 .. T - n_missing - 1
    out = y.copy()
    out[start:start + n_missing] = np.nan
    return out, start


# ---------------------------------------------------------------------------------------------------
# Metrics
# ---------------------------------------------------------------------------------------------------
def rms_error(pred: np.ndarray, truth: np.ndarray, rows: slice | np.ndarray | None = None) -> float:
    """RMS Euclidean error between a predicted mean and the ground truth on the same grid.

    ``sqrt(mean_k ||pred[k] - truth[k]||^2)`` over the rows ``rows`` (default: all rows).

    Parameters
    ----------
    pred, truth : (T, D) arrays on the same time grid.
    rows : optional row selection.

    Returns
    -------
    float, in the trajectories' units; NaN if no row is selected.
    """
    pred, truth = np.asarray(pred, float), np.asarray(truth, float)
    if pred.shape != truth.shape:
        from handover_sim.errors import ShapeError
        raise ShapeError(f"prediction {pred.shape} and truth {truth.shape} must have the same shape")
    e = pred - truth
    if rows is not None:
        e = e[rows]
    if len(e) == 0:
        return float("nan")
    return float(np.sqrt(np.mean(np.sum(e * e, axis=1))))


def phase_entropy(weights: np.ndarray) -> float:
    """Shannon entropy (nats) of normalized phase-sample weights p(alpha_j | D) (eq. 19).

    log(S) for a flat posterior over S samples, 0 when one sample has all the weight.
    """
    w = np.asarray(weights, float)
    w = w[w > 0]
    w = w / w.sum()
    return float(-(w * np.log(w)).sum())


# ---------------------------------------------------------------------------------------------------
# Experiment configurations
# ---------------------------------------------------------------------------------------------------
_ALL_PERCENTS = tuple(range(1, 101))


def _check_percents(name: str, ps: Sequence[float]) -> None:
    if len(ps) == 0 or any(not (0 < p <= 100) for p in ps):
        raise InvalidInputError(f"{name} must be a non-empty sequence of percentages in (0, 100], got {ps}")


@dataclass(frozen=True)
class PhaseEstimationConfig:
    """Sec. IV-A.1: online phase estimation and prediction on letters with one phase parameter.

    Attributes
    ----------
    data : the letter data set.
    n_basis : learner basis functions per coordinate.
    method : how the ProMP is trained, "lstsq" (the paper: linear regression + eq. 1) or "em".
    n_samples : phase samples alpha_j drawn from p(alpha) (the paper: 50). The same S samples are used
        for every test trajectory (one draw, as in the paper).
    percents : observed parts at which the test trajectory is predicted (the paper: 1, 2, ..., 100 %).
    posterior_percents : observed parts shown in Fig. 3 and used for the entropy summary.
    prediction_percents : observed parts shown in Fig. 4.
    summary_percents : observed parts whose RMS is listed in ``summary`` of the JSON.
    example_test : which test trajectory (index into the test set) Fig. 3 and 4 show.
    """

    data: LetterDataConfig = field(default_factory=LetterDataConfig)
    n_basis: int = 20
    method: str = "lstsq"
    n_samples: int = 50
    percents: tuple[float, ...] = _ALL_PERCENTS
    posterior_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    prediction_percents: tuple[float, ...] = (5, 40)
    summary_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    example_test: int = 0

    def __post_init__(self) -> None:
        _check_common(self)
        if self.method not in ("lstsq", "em"):
            from handover_sim.errors import UnknownNameError
            raise UnknownNameError("training method", self.method, ("lstsq", "em"))
        for name in ("posterior_percents", "prediction_percents", "summary_percents"):
            _check_subset(self, name)


@dataclass(frozen=True)
class MissingDataConfig:
    """Sec. IV-B: training trajectories with a random run of ``n_missing`` steps removed; a ProMP
    trained by EM (eq. 7-10) versus one trained by linear regression (ridge least squares per demo).

    Attributes
    ----------
    data : the letter data set (the same distribution as IV-A.1).
    n_missing : length of the removed run, steps (the paper: 180).
    n_basis, n_samples, percents, summary_percents : as in :class:`PhaseEstimationConfig`.
    em_max_iter : EM iterations at most.
    example_train : which training trajectory (index into the training set) Fig. 9 shows.
    n_shown : how many gapped training trajectories Fig. 8 shows (the paper: 3).
    """

    data: LetterDataConfig = field(default_factory=LetterDataConfig)
    n_missing: int = 180
    n_basis: int = 20
    n_samples: int = 50
    percents: tuple[float, ...] = _ALL_PERCENTS
    summary_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    em_max_iter: int = 100
    example_train: int = 0
    n_shown: int = 3

    def __post_init__(self) -> None:
        _check_common(self)
        _check_subset(self, "summary_percents")
        if not 1 <= self.n_missing <= self.data.min_steps - 2:
            raise InvalidInputError(
                f"n_missing must be in [1, min_steps - 2] = [1, {self.data.min_steps - 2}], "
                f"got {self.n_missing}")
        if self.em_max_iter < 1:
            raise InvalidInputError(f"em_max_iter must be >= 1, got {self.em_max_iter}")


@dataclass(frozen=True)
class PhaseParamsConfig:
    """Sec. IV-C: one versus two phase parameters on letters that change speed within the movement.

    Attributes
    ----------
    data : the two-phase letter data set.
    n_basis, n_samples : as in :class:`PhaseEstimationConfig`.
    n_phase_params : phase parameters of the multi-parameter model (eq. 11; the paper: 2).
    t_max : time limit of the multi-parameter phase, s; None -> ``t_max_factor`` x the longest training
        movement (the same rule as LinearPhase's default limit, 2 x).
    t_max_factor : see ``t_max``.
    observed_percent : observed part of every test trajectory (the paper's Fig. 11: 30 %).
    percents : further observed parts at which both models are evaluated (a curve; may be empty).
    em_max_iter : EM iterations at most, both models.
    em_phase_samples : phase samples alpha_j per iteration of the two-parameter EM (eq. 12-18; the
        core's ``n_phase_samples``). 50 rather than the core's default 20: with 20 the EM sometimes
        settles with a too narrow Sigma_alpha and a lower likelihood (seen for 1 of 5 seeds).
    em_alpha_init_spread : the core's ``alpha_init_spread`` for the two-parameter EM (initial
        Sigma_alpha = covariance of the demos' constant rates + (spread * mean rate)^2 I); None = the
        core's default (0.3). 1.0 here: the constant-rate start has no spread in the slow-fast
        direction, and with 0.3 the sampling EM often ends with Sigma_alpha 10-100x too narrow in it
        (then two parameters predict no better than one); with 1.0 it did so in 1 of 7 seeds.
    example_test : which test trajectory Fig. 11 shows.
    """

    data: TwoPhaseDataConfig = field(default_factory=TwoPhaseDataConfig)
    n_basis: int = 20
    n_samples: int = 50
    n_phase_params: int = 2
    t_max: float | None = None
    t_max_factor: float = 2.0
    observed_percent: float = 30.0
    percents: tuple[float, ...] = (10, 20, 30, 40, 50, 60, 70, 80, 90)
    em_max_iter: int = 100
    em_phase_samples: int = 50
    em_alpha_init_spread: float | None = 1.0
    example_test: int = 0

    def __post_init__(self) -> None:
        if self.em_phase_samples < 1:
            raise InvalidInputError(f"em_phase_samples must be >= 1, got {self.em_phase_samples}")
        if self.em_alpha_init_spread is not None and not (
                self.em_alpha_init_spread >= 0 and math.isfinite(self.em_alpha_init_spread)):
            raise InvalidInputError(f"em_alpha_init_spread must be None or finite >= 0, got {self.em_alpha_init_spread}")
        if self.n_basis < 2 or self.n_samples < 1 or self.n_phase_params < 2:
            raise InvalidInputError(
                f"need n_basis >= 2, n_samples >= 1, n_phase_params >= 2, got {self.n_basis}, "
                f"{self.n_samples}, {self.n_phase_params}")
        if self.t_max is not None and not (self.t_max > 0 and math.isfinite(self.t_max)):
            raise InvalidInputError(f"t_max must be None or > 0 s, got {self.t_max}")
        if not (self.t_max_factor >= 1 and math.isfinite(self.t_max_factor)):
            raise InvalidInputError(f"t_max_factor must be finite and >= 1, got {self.t_max_factor}")
        _check_percents("observed_percent", (self.observed_percent,))
        if self.percents:
            _check_percents("percents", self.percents)
        n_test = self.data.letters.n_trajectories - self.data.letters.n_train
        if not 0 <= self.example_test < n_test:
            raise InvalidInputError(f"example_test must be in [0, {n_test}), got {self.example_test}")
        if self.em_max_iter < 1:
            raise InvalidInputError(f"em_max_iter must be >= 1, got {self.em_max_iter}")


def _check_common(cfg: Any) -> None:
    if cfg.n_basis < 2 or cfg.n_samples < 1:
        raise InvalidInputError(f"need n_basis >= 2 and n_samples >= 1, got {cfg.n_basis}, {cfg.n_samples}")
    _check_percents("percents", cfg.percents)
    n_test = cfg.data.n_trajectories - cfg.data.n_train
    ex = getattr(cfg, "example_test", 0)
    if not 0 <= ex < n_test:
        raise InvalidInputError(f"example_test must be in [0, {n_test}), got {ex}")
    ex = getattr(cfg, "example_train", 0)
    if not 0 <= ex < cfg.data.n_train:
        raise InvalidInputError(f"example_train must be in [0, {cfg.data.n_train}), got {ex}")


def _check_subset(cfg: Any, name: str) -> None:
    sub = getattr(cfg, name)
    _check_percents(name, sub)
    missing = [p for p in sub if p not in cfg.percents]
    if missing:
        raise InvalidInputError(f"{name} must be among percents; {missing} are not")


# ---------------------------------------------------------------------------------------------------
# Helpers: seeds, JSON, the observe-and-predict sweep
# ---------------------------------------------------------------------------------------------------
def _seeds(rng: int | np.random.Generator | None, n: int) -> list[int]:
    """n independent integer seeds derived from ``rng`` (deterministic for an int seed)."""
    if isinstance(rng, np.random.Generator):
        return [int(s) for s in rng.integers(0, 2**63 - 1, size=n)]
    if rng is not None and not isinstance(rng, (int, np.integer)):
        raise InvalidInputError(f"rng must be an int seed or a numpy.random.Generator, got {type(rng).__name__}")
    return [int(s) for s in np.random.SeedSequence(rng).generate_state(n, dtype=np.uint64) >> np.uint64(1)]


def _jsonable(x: Any) -> Any:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        return _jsonable(dataclasses.asdict(x))
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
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


def _write_json(path: Path, obj: dict[str, Any]) -> Path:
    """Write ``obj`` as JSON atomically (non-finite floats become null)."""
    with atomic_path(path) as tmp, open(tmp, "w") as f:
        json.dump(_jsonable(obj), f, indent=1, allow_nan=False)
        f.write("\n")
    return path


def _n_rows(percent: float, T: int) -> int:
    """Rows observed at ``percent`` of a T-row trajectory: round(percent / 100 * T), at least 1."""
    return int(min(T, max(1, round(percent / 100.0 * T))))


def _progress(total: int, desc: str, enabled: bool):
    from tqdm.auto import tqdm

    return tqdm(total=total, desc=desc, disable=not enabled, leave=True, dynamic_ncols=True)


@dataclass
class _Sweep:
    """Results of observing one test trajectory progressively. Arrays are over the percents."""

    rms: np.ndarray
    rms_unobserved: np.ndarray
    entropy: np.ndarray
    alpha_mean: np.ndarray  # (n_percents, P)
    duration: np.ndarray
    log_evidence: np.ndarray
    kept: dict[float, Any]  # percent -> Prediction for the requested percents
    refused: int = 0  # checkpoints the model refused (observation longer than its longest duration)


def _sweep(model: Any, y_obs: np.ndarray, y_true: np.ndarray, dt: float, percents: Sequence[float],
           *, n_samples: int, seed: int, keep: Sequence[float] = ()) -> _Sweep:
    """Observe ``y_obs`` row by row and predict the whole trajectory at each percentage.

    Uses the core's online predictor (incremental, eq. 19-26); the prediction is evaluated on the true
    grid (``horizon = T``) and compared with ``y_true``. The phase samples come from ``seed``, so every
    call with the same seed uses the same S samples. If the model refuses an observation (a movement
    longer than the longest duration it allows), that checkpoint and all later ones are NaN and
    counted in ``refused``.
    """
    T = len(y_true)
    # the model's longest movement (s): observations beyond it are refused by the core
    max_rows = int(math.floor(float(getattr(model, "max_duration_", math.inf)) / dt + 1e-9)) + 1 \
        if math.isfinite(float(getattr(model, "max_duration_", math.inf))) else T
    rows = sorted({_n_rows(p, T): None for p in percents if _n_rows(p, T) <= max_rows})
    by_rows: dict[int, Any] = {}
    online = getattr(model, "online", None)
    if online is not None:
        op = online(n_samples=n_samples, rng=seed)
        want = set(rows)
        for k in range(max(rows, default=0)):
            op.update(y_obs[k])
            if k + 1 in want:
                by_rows[k + 1] = op.predict(horizon=T)
    else:  # batch fallback: the same samples every time (same seed)
        for m in rows:
            by_rows[m] = model.predict(y_obs[:m], dt, n_samples=n_samples, rng=seed, horizon=T)
    n = len(percents)
    out = _Sweep(np.empty(n), np.empty(n), np.empty(n), None, np.empty(n), np.empty(n), {})  # type: ignore[arg-type]
    alphas = []
    for i, p in enumerate(percents):
        m = _n_rows(p, T)
        pr = by_rows.get(m)
        if pr is None:
            out.rms[i] = out.rms_unobserved[i] = out.entropy[i] = np.nan
            out.duration[i] = out.log_evidence[i] = np.nan
            alphas.append(np.full(np.shape(getattr(model, "mu_alpha_", [0.0])), np.nan))
            out.refused += 1
            continue
        mean = np.asarray(pr.mean)[:T]
        out.rms[i] = rms_error(mean, y_true)
        out.rms_unobserved[i] = rms_error(mean, y_true, slice(m, T))
        w = np.asarray(pr.weights, float)
        out.entropy[i] = phase_entropy(w)
        ps = np.asarray(pr.phase_samples, float).reshape(len(w), -1)
        alphas.append(w @ ps)
        out.duration[i] = float(pr.duration)
        out.log_evidence[i] = float(pr.log_evidence)
        if p in keep:
            out.kept[p] = pr
    out.alpha_mean = np.asarray(alphas)
    return out


def _stats(a: np.ndarray) -> tuple[list[float], list[float]]:
    """Mean and (population) std over axis 0, NaNs ignored."""
    return np.nanmean(a, axis=0).tolist(), np.nanstd(a, axis=0).tolist()


def _at(percents: Sequence[float], values: np.ndarray, wanted: Sequence[float]) -> dict[str, Any]:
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


def _promp():
    """The core's public API (imported late so that the generators work without it)."""
    from handover_sim.promp import MultiPhase, ProMP

    return ProMP, MultiPhase


def _pred_arrays(pr: Any, T: int) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(pr.mean, float)[:T].copy(), np.maximum(np.asarray(pr.var, float)[:T], 0.0)


# ---------------------------------------------------------------------------------------------------
# IV-A.1: online phase estimation
# ---------------------------------------------------------------------------------------------------
def run_phase_estimation(config: PhaseEstimationConfig | None = None, out_dir: str | os.PathLike | None = None,
                         *, rng: int | np.random.Generator | None = 0, progress: bool = True
                         ) -> dict[str, Any]:
    """Sec. IV-A.1: train on 20 letters (least squares + eq. 1), predict 20 test letters online.

    For every test trajectory the model observes 1 %, 2 %, ... of it (``config.percents``) and predicts
    the whole trajectory (eq. 19-26) with S phase samples drawn once from p(alpha).

    Parameters
    ----------
    config : the experiment; default :class:`PhaseEstimationConfig()`.
    out_dir : folder for ``phase_estimation.json`` and the figures ``fig2_letters.png``,
        ``fig3_phase_posterior.png``, ``fig4_predictions.png``, ``fig5_rms.png``; None writes nothing.
    rng : int seed or Generator; seeds the data, the fit and the phase samples.
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``,
    ``rms_definition``, ``percents`` (P,), ``rms`` (n_test, P), ``rms_unobserved`` (n_test, P),
    ``rms_mean``/``rms_std`` (P,), ``entropy`` (n_test, P) nats, ``entropy_mean`` (P,),
    ``alpha_mean`` (n_test, P) posterior-mean alpha 1/s, ``alpha_true`` (n_test,),
    ``alpha_rel_error_mean`` (P,), ``refused`` (number of (test, percent) predictions the model refused
    because the observation was longer than it allows; their entries are null), ``example`` (Fig. 3
    weights and samples), ``model``,
    ``summary`` ({"rms": {percent: {mean, std}}, "entropy": ...}), ``figures``, ``wall_time_s``.
    """
    cfg = config or PhaseEstimationConfig()
    t0 = time.perf_counter()
    s_data, s_fit, s_pred = _seeds(rng, 3)
    data = make_letters(cfg.data, rng=s_data)
    ProMP, _ = _promp()
    model = ProMP(2, n_basis=cfg.n_basis)
    model.fit(data.train(), data.dt, method=cfg.method, rng=s_fit)
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    a_true = data.alphas[data.test_idx, 0]
    P, n_test = len(cfg.percents), len(test_obs)
    rms, rms_u, ent = np.empty((n_test, P)), np.empty((n_test, P)), np.empty((n_test, P))
    a_mean = np.empty((n_test, P))
    keep = set(cfg.posterior_percents) | set(cfg.prediction_percents)
    example: dict[str, Any] = {}
    refused = 0
    with _progress(n_test, "IV-A.1 phase estimation", progress) as bar:
        for j in range(n_test):
            sw = _sweep(model, test_obs[j], test_true[j], data.dt, cfg.percents, n_samples=cfg.n_samples,
                        seed=s_pred, keep=keep if j == cfg.example_test else ())
            refused += sw.refused
            rms[j], rms_u[j], ent[j], a_mean[j] = sw.rms, sw.rms_unobserved, sw.entropy, sw.alpha_mean[:, 0]
            if j == cfg.example_test:
                example = {"kept": sw.kept}
            bar.update(1)
    kept = example.pop("kept")
    T_ex = len(test_true[cfg.example_test])
    any_pred = next(iter(kept.values()))
    example.update({
        "test_index": cfg.example_test,
        "alpha_true": float(a_true[cfg.example_test]),
        "alpha_samples": np.asarray(any_pred.phase_samples, float).ravel(),
        "posterior_weights": {f"{p:g}": np.asarray(kept[p].weights, float) for p in cfg.posterior_percents},
        "n_observed": {f"{p:g}": _n_rows(p, T_ex) for p in cfg.prediction_percents},
    })
    rel = np.abs(a_mean - a_true[:, None]) / a_true[:, None]
    mu, sd = _stats(rms)
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.phase_estimation/{SCHEMA_VERSION}",
        "experiment": "IV-A.1 online phase estimation and prediction",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "rms_definition": RMS_DEFINITION,
        "percents": list(cfg.percents),
        "rms": rms, "rms_unobserved": rms_u, "rms_mean": mu, "rms_std": sd,
        "entropy": ent, "entropy_mean": _stats(ent)[0],
        "alpha_true": a_true, "alpha_mean": a_mean, "alpha_rel_error_mean": _stats(rel)[0],
        "refused": refused,
        "example": example,
        "model": _model_summary(model),
        "summary": {
            "rms": _at(cfg.percents, rms, cfg.summary_percents),
            "entropy": _at(cfg.percents, ent, cfg.posterior_percents),
            "alpha_rel_error": _at(cfg.percents, rel, cfg.posterior_percents),
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        figs.append(str(plots.plot_letter_dataset(out / "fig2_letters.png", data.trajectories, data.dt)))
        figs.append(str(plots.plot_phase_posterior(
            out / "fig3_phase_posterior.png", example["alpha_samples"],
            {p: kept[p].weights for p in cfg.posterior_percents}, example["alpha_true"])))
        figs.append(str(plots.plot_letter_predictions(
            out / "fig4_predictions.png", test_true[cfg.example_test], data.dt,
            {p: _pred_arrays(kept[p], T_ex) for p in cfg.prediction_percents},
            {p: _n_rows(p, T_ex) for p in cfg.prediction_percents},
            title="Predictions after observing part of a test trajectory (Fig. 4)")))
        figs.append(str(plots.plot_rms_curves(
            out / "fig5_rms.png", cfg.percents, {f"ProMP ({cfg.method})": (np.array(mu), np.array(sd))},
            title=f"Observed part vs RMS error, mean +- std over {n_test} tests (Fig. 5)")))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        _write_json(Path(out_dir) / "phase_estimation.json", res)
    return _jsonable(res)


def _model_summary(model: Any) -> dict[str, Any]:
    """Fitted quantities worth keeping in the JSON (whatever the core exposes)."""
    out: dict[str, Any] = {}
    for name in ("noise_var_", "mu_alpha_", "Sigma_alpha_", "n_iter_"):
        if hasattr(model, name):
            out[name.rstrip("_")] = np.asarray(getattr(model, name)).tolist()
    hist = getattr(model, "log_likelihood_history_", None)
    if hist is not None and len(hist):
        out["log_likelihood_first"], out["log_likelihood_last"] = float(hist[0]), float(hist[-1])
        out["n_log_likelihood"] = len(hist)
    return out


# ---------------------------------------------------------------------------------------------------
# IV-B: missing data, EM versus linear regression
# ---------------------------------------------------------------------------------------------------
def _approximation(model: Any, gapped: np.ndarray, alpha: float, dt: float) -> np.ndarray:
    """(T, 2) EM approximation of a gapped training trajectory (Fig. 9(b)).

    The posterior mean of the weights given the observed rows and the demo's own phase parameter
    (``predict(..., alpha=alpha)``) mapped back to the trajectory: for the EM model this is the E-step
    of eq. (8) at convergence.
    """
    T = len(gapped)
    pr = model.predict(gapped, dt, alpha=alpha, horizon=T)
    return np.asarray(pr.mean, float)[:T].copy()


def _regression_approximation(model: Any, gapped: np.ndarray, alpha: float, dt: float) -> np.ndarray:
    """(T, 2) linear-regression approximation of a gapped training trajectory (Fig. 9(a)).

    Eq. (3) solved for this demo alone, per DoF on its observed rows, with the model's basis
    (public ``GaussianBasis``) and the core's documented ridge ``lam = ridge * tr(Psi^T Psi) / N``:
    the per-demo weights the "lstsq" fit builds its Gaussian from (the core does not store them).
    """
    from handover_sim.promp import GaussianBasis

    T = len(gapped)
    basis = GaussianBasis(model.n_basis, width=model.basis_width)
    Psi = basis(np.clip(alpha * np.arange(T) * dt, 0.0, 1.0))  # eq. (4), z = alpha t (eq. 1)
    out = np.empty((T, gapped.shape[1]))
    for d in range(gapped.shape[1]):
        ok = ~np.isnan(gapped[:, d])
        A = Psi[ok].T @ Psi[ok]
        lam = model.ridge * max(np.trace(A) / model.n_basis, 1e-12)
        w = np.linalg.solve(A + lam * np.eye(model.n_basis), Psi[ok].T @ gapped[ok, d])
        out[:, d] = Psi @ w
    return out


def run_missing_data(config: MissingDataConfig | None = None, out_dir: str | os.PathLike | None = None,
                     *, rng: int | np.random.Generator | None = 0, progress: bool = True
                     ) -> dict[str, Any]:
    """Sec. IV-B: remove a random run of 180 steps from every training letter; train by EM and by
    linear regression; compare their predictions of the (complete) test letters.

    Parameters
    ----------
    config : the experiment; default :class:`MissingDataConfig()`.
    out_dir : folder for ``missing_data.json`` and ``fig8_gapped_training.png``,
        ``fig9_approximation.png``, ``fig10_rms_em_vs_lstsq.png``; None writes nothing.
    rng : int seed or Generator (data, gaps, fits, phase samples).
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``,
    ``rms_definition``, ``gaps`` (start row, length, fraction missing per training trajectory),
    ``percents``, and per method m in {"em", "lstsq"}: ``rms[m]`` (n_test, P), ``rms_mean[m]``,
    ``rms_std[m]`` (P,), ``rms_unobserved[m]``; ``gap_reconstruction_rms[m]`` (n_train,) RMS of the
    approximation (Fig. 9) over the removed rows against the truth; ``em_better_fraction`` (P,) share of
    tests where EM's RMS is below regression's; ``refused`` {m: int} (see :func:`run_phase_estimation`);
    ``model``; ``summary``; ``figures``; ``wall_time_s``.
    """
    cfg = config or MissingDataConfig()
    t0 = time.perf_counter()
    s_data, s_gap, s_em, s_ls, s_pred = _seeds(rng, 5)
    data = make_letters(cfg.data, rng=s_data)
    g = np.random.default_rng(s_gap)
    train_true = [data.truth[i] for i in data.train_idx]
    gapped, starts = [], []
    for y in data.train():
        yg, st = remove_random_run(y, cfg.n_missing, rng=g)
        gapped.append(yg)
        starts.append(st)
    frac = np.array([cfg.n_missing / len(y) for y in gapped])
    ProMP, _ = _promp()
    models = {
        "em": ProMP(2, n_basis=cfg.n_basis).fit(gapped, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_em),
        "lstsq": ProMP(2, n_basis=cfg.n_basis).fit(gapped, data.dt, method="lstsq", rng=s_ls),
    }
    a_train = data.alphas[data.train_idx, 0]
    approx = {
        "em": [_approximation(models["em"], y, a, data.dt) for y, a in zip(gapped, a_train)],
        "lstsq": [_regression_approximation(models["lstsq"], y, a, data.dt) for y, a in zip(gapped, a_train)],
    }
    gap_rms = {m: np.array([rms_error(ap[i], train_true[i], slice(starts[i], starts[i] + cfg.n_missing))
                            for i in range(len(gapped))]) for m, ap in approx.items()}
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    P, n_test = len(cfg.percents), len(test_obs)
    rms = {m: np.empty((n_test, P)) for m in models}
    rms_u = {m: np.empty((n_test, P)) for m in models}
    refused = {m: 0 for m in models}
    with _progress(n_test * len(models), "IV-B missing data (EM vs lstsq)", progress) as bar:
        for m, mod in models.items():
            for j in range(n_test):
                sw = _sweep(mod, test_obs[j], test_true[j], data.dt, cfg.percents,
                            n_samples=cfg.n_samples, seed=s_pred)
                refused[m] += sw.refused
                rms[m][j], rms_u[m][j] = sw.rms, sw.rms_unobserved
                bar.update(1)
    stats = {m: _stats(rms[m]) for m in models}
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.missing_data/{SCHEMA_VERSION}",
        "experiment": "IV-B missing data: EM versus linear regression",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "rms_definition": RMS_DEFINITION,
        "gaps": {"start": starts, "length": cfg.n_missing, "fraction_missing": frac,
                 "fraction_min": float(frac.min()), "fraction_max": float(frac.max())},
        "percents": list(cfg.percents),
        "rms": rms, "rms_unobserved": rms_u,
        "rms_mean": {m: s[0] for m, s in stats.items()}, "rms_std": {m: s[1] for m, s in stats.items()},
        "em_better_fraction": (rms["em"] < rms["lstsq"]).mean(axis=0),
        "refused": refused,
        "gap_reconstruction_rms": gap_rms,
        "model": {m: _model_summary(mod) for m, mod in models.items()},
        "summary": {
            "rms": {m: _at(cfg.percents, rms[m], cfg.summary_percents) for m in models},
            "gap_reconstruction_rms": {m: {"mean": float(v.mean()), "std": float(v.std())}
                                       for m, v in gap_rms.items()},
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        k = min(cfg.n_shown, len(gapped))
        figs.append(str(plots.plot_gapped_training(out / "fig8_gapped_training.png", gapped[:k],
                                                   train_true[:k], data.dt)))
        i = cfg.example_train
        figs.append(str(plots.plot_approximations(
            out / "fig9_approximation.png", gapped[i], train_true[i],
            {"(a) linear regression": approx["lstsq"][i], "(b) EM": approx["em"][i]}, data.dt)))
        figs.append(str(plots.plot_rms_curves(
            out / "fig10_rms_em_vs_lstsq.png", cfg.percents,
            {"trained by EM": tuple(map(np.array, stats["em"])),
             "trained by linear regression": tuple(map(np.array, stats["lstsq"]))},
            title=f"Training data with {cfg.n_missing}-step gaps: RMS over {n_test} tests (Fig. 10)")))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        _write_json(Path(out_dir) / "missing_data.json", res)
    return _jsonable(res)


# ---------------------------------------------------------------------------------------------------
# IV-C: one versus two phase parameters
# ---------------------------------------------------------------------------------------------------
def run_phase_params(config: PhaseParamsConfig | None = None, out_dir: str | os.PathLike | None = None,
                     *, rng: int | np.random.Generator | None = 0, progress: bool = True
                     ) -> dict[str, Any]:
    """Sec. IV-C: on letters that start slow and end fast (or the reverse), compare a ProMP with one
    phase parameter (eq. 1, EM of eq. 7-10) with one with two (eq. 11, EM of eq. 12-18).

    Parameters
    ----------
    config : the experiment; default :class:`PhaseParamsConfig()`.
    out_dir : folder for ``phase_params.json``, ``fig11_one_vs_two.png``, ``fig_two_phase_letters.png``
        and ``fig_rms_one_vs_two.png``; None writes nothing.
    rng : int seed or Generator (data, fits, phase samples).
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``, ``t_max``,
    ``rms_definition``, ``observed_percent``, ``rms_at_observed`` {"one", "two"} (n_test,),
    ``summary`` {"one": {mean, std}, "two": {mean, std}, "two_better_fraction"}, ``percents``,
    ``rms_mean``/``rms_std`` {"one", "two"} (P,), ``rms`` {"one", "two"} (n_test, P),
    ``rms_unobserved_at_observed``, ``refused`` {"one", "two"}, ``model``, ``figures``, ``wall_time_s``.
    """
    cfg = config or PhaseParamsConfig()
    t0 = time.perf_counter()
    s_data, s_one, s_two, s_pred = _seeds(rng, 4)
    data = make_two_phase_letters(cfg.data, rng=s_data)
    ProMP, MultiPhase = _promp()
    train = data.train()
    longest = max(len(y) for y in train) * data.dt
    t_max = cfg.t_max if cfg.t_max is not None else cfg.t_max_factor * longest
    with _progress(2, "IV-C fitting one- and two-parameter models", progress) as bar:
        one = ProMP(2, n_basis=cfg.n_basis).fit(train, data.dt, method="em", max_iter=cfg.em_max_iter,
                                                rng=s_one)
        bar.update(1)
        opts = {} if cfg.em_alpha_init_spread is None else {"alpha_init_spread": cfg.em_alpha_init_spread}
        two = ProMP(2, n_basis=cfg.n_basis, phase=MultiPhase(cfg.n_phase_params, t_max),
                    n_phase_samples=cfg.em_phase_samples, **opts).fit(
            train, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_two)
        bar.update(1)
    models = {"one": one, "two": two}
    percents = sorted(set(cfg.percents) | {cfg.observed_percent})
    i_obs = percents.index(cfg.observed_percent)
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    n_test = len(test_obs)
    rms = {m: np.empty((n_test, len(percents))) for m in models}
    rms_u = {m: np.empty((n_test, len(percents))) for m in models}
    kept: dict[str, Any] = {}
    refused = {m: 0 for m in models}
    with _progress(n_test * 2, "IV-C one vs two phase parameters", progress) as bar:
        for m, mod in models.items():
            for j in range(n_test):
                sw = _sweep(mod, test_obs[j], test_true[j], data.dt, percents, n_samples=cfg.n_samples,
                            seed=s_pred, keep=(cfg.observed_percent,) if j == cfg.example_test else ())
                refused[m] += sw.refused
                rms[m][j], rms_u[m][j] = sw.rms, sw.rms_unobserved
                if j == cfg.example_test:
                    kept[m] = sw.kept[cfg.observed_percent]
                bar.update(1)
    at = {m: rms[m][:, i_obs] for m in models}
    stats = {m: _stats(rms[m]) for m in models}
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.phase_params/{SCHEMA_VERSION}",
        "experiment": "IV-C one versus two phase parameters",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "t_max": t_max,
        "rms_definition": RMS_DEFINITION,
        "observed_percent": cfg.observed_percent,
        "rms_at_observed": at,
        "rms_unobserved_at_observed": {m: rms_u[m][:, i_obs] for m in models},
        "percents": percents,
        "rms": rms, "rms_mean": {m: s[0] for m, s in stats.items()}, "rms_std": {m: s[1] for m, s in stats.items()},
        "refused": refused,
        "model": {m: _model_summary(mod) for m, mod in models.items()},
        "summary": {
            **{m: {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v))} for m, v in at.items()},
            "two_better_fraction": float((at["two"] < at["one"]).mean()),
            "paper_golf_cm": {"two": {"mean": 18.93, "std": 8.23}, "one": {"mean": 24.69, "std": 13.52}},
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        figs.append(str(plots.plot_letter_dataset(out / "fig_two_phase_letters.png", data.trajectories,
                                                  data.dt, title='Two-phase letters "a" (Sec. IV-C)')))
        T_ex = len(test_true[cfg.example_test])
        figs.append(str(plots.plot_phase_model_comparison(
            out / "fig11_one_vs_two.png", test_true[cfg.example_test], _n_rows(cfg.observed_percent, T_ex),
            {"two phase parameters": _pred_arrays(kept["two"], T_ex),
             "one phase parameter": _pred_arrays(kept["one"], T_ex)}, data.dt, train=train,
            title=f"Prediction (mean +- 2 sigma) after observing {cfg.observed_percent:g}% (Fig. 11)")))
        figs.append(str(plots.plot_rms_curves(
            out / "fig_rms_one_vs_two.png", percents,
            {"two phase parameters": tuple(map(np.array, stats["two"])),
             "one phase parameter": tuple(map(np.array, stats["one"]))},
            title=f"Two-phase letters: RMS over {n_test} tests", colors=("red", "green"))))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        _write_json(Path(out_dir) / "phase_params.json", res)
    return _jsonable(res)


# ---------------------------------------------------------------------------------------------------
# All three
# ---------------------------------------------------------------------------------------------------
def quick_configs() -> tuple[PhaseEstimationConfig, MissingDataConfig, PhaseParamsConfig]:
    """Small variants (12 train, 6 test letters, every 5 %) for smoke runs and tests."""
    d = LetterDataConfig(n_trajectories=18, n_train=12)
    ps = tuple(range(5, 101, 5))
    return (
        PhaseEstimationConfig(data=d, percents=ps),
        MissingDataConfig(data=d, percents=ps, em_max_iter=50),
        PhaseParamsConfig(data=TwoPhaseDataConfig(letters=d), percents=(10, 50, 90), em_max_iter=20),
    )


def run_letters(out_dir: str | os.PathLike, *, quick: bool = False, seed: int = 0, progress: bool = True
                ) -> dict[str, Any]:
    """Run the three letter experiments (IV-A.1, IV-B, IV-C), writing figures and JSON to ``out_dir``.

    Parameters
    ----------
    out_dir : output folder (created); gets ``phase_estimation.json``, ``missing_data.json``,
        ``phase_params.json``, ``letters_summary.json`` and the PNG figures.
    quick : use :func:`quick_configs` (fewer letters, coarser sweep).
    seed : one integer seed for everything; the three experiments get independent child seeds.
    progress : tqdm progress bars.

    Returns
    -------
    dict with the three experiments' ``summary`` blocks, their JSON paths and the wall times (s).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if quick:
        c1, c2, c3 = quick_configs()
    else:
        c1, c2, c3 = PhaseEstimationConfig(), MissingDataConfig(), PhaseParamsConfig()
    s1, s2, s3 = _seeds(seed, 3)
    t0 = time.perf_counter()
    r1 = run_phase_estimation(c1, out, rng=s1, progress=progress)
    r2 = run_missing_data(c2, out, rng=s2, progress=progress)
    r3 = run_phase_params(c3, out, rng=s3, progress=progress)
    summary = {
        "schema": f"handover_sim.letters.summary/{SCHEMA_VERSION}",
        "seed": seed, "quick": quick,
        "phase_estimation": {"json": str(out / "phase_estimation.json"), **r1["summary"],
                             "wall_time_s": r1["wall_time_s"]},
        "missing_data": {"json": str(out / "missing_data.json"), **r2["summary"],
                         "wall_time_s": r2["wall_time_s"]},
        "phase_params": {"json": str(out / "phase_params.json"), **r3["summary"],
                         "wall_time_s": r3["wall_time_s"]},
        "wall_time_s": time.perf_counter() - t0,
    }
    _write_json(out / "letters_summary.json", summary)
    if progress:
        print(format_summary(summary))
    return _jsonable(summary)


def format_summary(summary: dict[str, Any]) -> str:
    """Human-readable lines of :func:`run_letters`' result."""
    lines = []
    pe = summary["phase_estimation"]["rms"]
    lines.append("IV-A.1 RMS (letter units) at observed %: " +
                 ", ".join(f"{p}%: {v['mean']:.4f} +- {v['std']:.4f}" for p, v in pe.items()))
    md = summary["missing_data"]["rms"]
    for m in ("em", "lstsq"):
        lines.append(f"IV-B   {m:5s} RMS at observed %: " +
                     ", ".join(f"{p}%: {v['mean']:.4f} +- {v['std']:.4f}" for p, v in md[m].items()))
    gr = summary["missing_data"]["gap_reconstruction_rms"]
    lines.append("IV-B   gap reconstruction RMS (training): " +
                 ", ".join(f"{m}: {v['mean']:.4f} +- {v['std']:.4f}" for m, v in gr.items()))
    pp = summary["phase_params"]
    lines.append(f"IV-C   RMS after 30%: two params {pp['two']['mean']:.4f} +- {pp['two']['std']:.4f}, "
                 f"one param {pp['one']['mean']:.4f} +- {pp['one']['std']:.4f} "
                 f"(two better on {100 * pp['two_better_fraction']:.0f}% of tests)")
    lines.append(f"wall time {summary['wall_time_s']:.1f} s")
    return "\n".join(lines)
