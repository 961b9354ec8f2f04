"""The letter data sets: letters "a" with one phase parameter (Sec. IV-A.1, IV-B) and letters whose
speed changes within the movement (Sec. IV-C), and the removal of a random run of rows (Sec. IV-B).

The generators evaluate their own normalized Gaussian basis: they must not depend on the learner
they are used to test, so nothing here imports :mod:`handover_sim.promp`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.experiments.letters.common import TrainTestSplit, as_rng

__all__ = ["LetterDataConfig", "TwoPhaseDataConfig", "LetterSet", "letter_template", "render_letter",
           "make_letters", "make_two_phase_letters", "two_phase_profile", "remove_random_run"]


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
class LetterSet(TrainTestSplit):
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


def render_letter(w: np.ndarray, z: np.ndarray, n_basis: int) -> np.ndarray:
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
    g = as_rng(rng)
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
        y = render_letter(W[i], z, N)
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
    g = as_rng(rng)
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
        y = render_letter(W[i], z, N)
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
        raise ShapeError(f"expected a (T, D) trajectory, got shape {y.shape}")
    T = len(y)
    if not 0 <= n_missing <= T - 2:
        raise InvalidInputError(f"n_missing must be in [0, T - 2] = [0, {T - 2}], got {n_missing}")
    g = as_rng(rng)
    start = int(g.integers(1, T - n_missing))  # 1 .. T - n_missing - 1
    out = y.copy()
    out[start:start + n_missing] = np.nan
    return out, start


