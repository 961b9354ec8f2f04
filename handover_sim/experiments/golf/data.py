"""A scripted golf-putting data set: 3-D putter-head positions of strokes by several putters.

Every stroke is a backswing, a short transition at the top and a forward stroke through the ball
into the follow-through, with

* **tempo**: the backswing takes ``T_back`` s and the downswing (top to impact) ``T_back / ratio``;
  each putter has their own backswing time and tempo ratio, and every putt varies around them;
* **amplitude scaling with the putt's length**: backswing amplitude ``A = a0 + a1 * distance`` with
  a per-putt relative variation, while the stroke's timing does not depend on the distance;
* **path**: x along the target line (ball at x = 0, backswing towards negative x), y across it
  (the head swings inside on an arc, y = -x^2 / (2 R_inside)), z up (the head rises on both sides of
  the low point, z = x^2 / (2 R_up)); each stroke adds a smooth random deviation to y and z and white
  measurement noise to all three coordinates.

Sources of the numbers (see :class:`PuttingConfig` for each default):

* tempo ratio about 2:1 (backswing : downswing) in skilled putters, backswing about 0.6-0.8 s and
  downswing about 0.3-0.4 s: the putting tempo commonly reported for skilled putters (e.g. the 2:1
  "tour tempo" of Novosel & Garrity, 2004). The population means (0.7 s, 2.0) sit in the middle of
  these ranges; the per-putter spread (std 0.07 s of the backswing time, 0.2 of the ratio) and the
  per-putt spread (4 % of the time, 0.1 of the ratio) are plausible choices, not measured values.
* the stroke's duration roughly independent of the putt's length while the backswing amplitude
  grows with it: Delay et al. (1997, Human Movement Science 16) and Craig et al. (2000, Nature 405)
  report this for skilled putters. The amplitude law ``0.04 m + 0.05 * distance`` (14 cm for a 2 m putt,
  34 cm for a 6 m putt) and the follow-through of 1.0-1.3 times the backswing are plausible choices.
* putt lengths uniform on 1-6 m, the transition at the top (0.06 s), the follow-through's duration
  (equal to the downswing's), the arcs' radii (inside 2.5 m, up 1.5 m: a few cm of inside and upward
  travel on a 30 cm backswing), the smooth deviations (std 4 mm, correlation time 0.2 s) and the
  measurement noise (std 1 mm, a motion-capture order of magnitude) are plausible choices.
* ``dt = 0.01 s`` (100 Hz) is a common motion-capture rate.

The time profile of each segment is a minimum-jerk blend (Flash & Hogan 1985), the usual model of a
smooth point-to-point movement; the forward stroke is one blend from the top to the end of the
follow-through, so the head is fastest near the ball when the follow-through matches the backswing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError
from handover_sim.experiments.letters.common import TrainTestSplit, as_rng

__all__ = ["PuttingConfig", "PuttingSet", "make_putts", "min_jerk", "stroke", "x_min_row"]


@dataclass(frozen=True)
class PuttingConfig:
    """The putting data set.

    Attributes
    ----------
    n_putters : number of virtual putters (each with their own tempo).
    strokes_per_putter : strokes per putter.
    n_train : how many of all strokes are, at random, training strokes; the rest are test strokes.
    dt : sampling step, s.
    back_time_mean : population mean of a putter's backswing time, s (0.7: the middle of 0.6-0.8 s).
    back_time_putter_std : std of the putters' backswing times around the mean, s.
    back_time_putt_rel_std : relative std of one putt's backswing time around its putter's.
    ratio_mean : population mean of the tempo ratio backswing time / downswing time (2.0).
    ratio_putter_std : std of the putters' tempo ratios.
    ratio_putt_std : std of one putt's tempo ratio around its putter's.
    ratio_min, ratio_max : tempo ratios are clipped into this range.
    top_time : transition at the top (the head nearly still), s.
    follow_time_factor : time from impact to the end of the follow-through, in units of the
        downswing time (1.0: the forward blend is symmetric about the ball when the follow-through
        amplitude equals the backswing's).
    distance_min, distance_max : putt lengths, m, drawn uniformly.
    amp_offset, amp_per_m : backswing amplitude ``amp_offset + amp_per_m * distance``, m and m/m.
    amp_rel_std : relative std of a putt's backswing amplitude around that law.
    follow_ratio_min, follow_ratio_max : follow-through amplitude / backswing amplitude, uniform.
    inside_radius, up_radius : radii of the head's arcs across the target line and upwards, m.
    wobble_std : std of the smooth per-stroke deviation of y and z, m.
    wobble_time : correlation time (std of the Gaussian smoothing kernel) of that deviation, s.
    noise_std : white measurement noise on x, y, z, m (the ground truth stays noise free).
    """

    n_putters: int = 4
    strokes_per_putter: int = 10
    n_train: int = 20
    dt: float = 0.01
    back_time_mean: float = 0.7
    back_time_putter_std: float = 0.07
    back_time_putt_rel_std: float = 0.04
    ratio_mean: float = 2.0
    ratio_putter_std: float = 0.2
    ratio_putt_std: float = 0.1
    ratio_min: float = 1.4
    ratio_max: float = 2.8
    top_time: float = 0.06
    follow_time_factor: float = 1.0
    distance_min: float = 1.0
    distance_max: float = 6.0
    amp_offset: float = 0.04
    amp_per_m: float = 0.05
    amp_rel_std: float = 0.08
    follow_ratio_min: float = 1.0
    follow_ratio_max: float = 1.3
    inside_radius: float = 2.5
    up_radius: float = 1.5
    wobble_std: float = 0.004
    wobble_time: float = 0.2
    noise_std: float = 0.001

    def __post_init__(self) -> None:
        for name in ("n_putters", "strokes_per_putter"):
            v = getattr(self, name)
            if not isinstance(v, (int, np.integer)) or v < 1:
                raise InvalidInputError(f"{name} must be an int >= 1, got {v!r}")
        n = self.n_putters * self.strokes_per_putter
        if not 2 <= self.n_train <= n - 1:
            raise InvalidInputError(f"need 2 <= n_train <= n_putters * strokes_per_putter - 1 = {n - 1}, "
                                    f"got n_train={self.n_train}")
        for name in ("dt", "back_time_mean", "ratio_mean", "top_time", "follow_time_factor",
                     "distance_min", "amp_per_m", "inside_radius", "up_radius", "wobble_time"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise InvalidInputError(f"{name} must be a positive finite number, got {v}")
        for name in ("back_time_putter_std", "back_time_putt_rel_std", "ratio_putter_std",
                     "ratio_putt_std", "amp_offset", "amp_rel_std", "wobble_std", "noise_std"):
            v = getattr(self, name)
            if not (v >= 0 and math.isfinite(v)):
                raise InvalidInputError(f"{name} must be finite and >= 0, got {v}")
        if not 0 < self.ratio_min <= self.ratio_mean <= self.ratio_max:
            raise InvalidInputError(f"need 0 < ratio_min <= ratio_mean <= ratio_max, got "
                                    f"{self.ratio_min}, {self.ratio_mean}, {self.ratio_max}")
        if not self.distance_min <= self.distance_max:
            raise InvalidInputError(f"need distance_min <= distance_max, got {self.distance_min}, "
                                    f"{self.distance_max}")
        if not 0 < self.follow_ratio_min <= self.follow_ratio_max:
            raise InvalidInputError(f"need 0 < follow_ratio_min <= follow_ratio_max, got "
                                    f"{self.follow_ratio_min}, {self.follow_ratio_max}")
        if self.back_time_mean < 5 * self.dt:
            raise InvalidInputError(f"back_time_mean must be >= 5 dt = {5 * self.dt} s, got {self.back_time_mean}")


@dataclass(frozen=True)
class PuttingSet(TrainTestSplit):
    """Generated strokes, split into train and test.

    Attributes
    ----------
    trajectories : list of K arrays (T_i, 3), noisy putter-head positions x, y, z, m.
    truth : list of K arrays (T_i, 3), the noise-free positions.
    putter : (K,) index of the putter of every stroke.
    distance : (K,) putt length, m.
    back_time, down_time, top_time : (K,) backswing, downswing (top to impact) and transition times, s.
    ratio : (K,) tempo ratio back_time / down_time.
    amplitude, follow : (K,) backswing and follow-through amplitudes along x, m.
    top_row, impact_row : (K,) row of the top of the backswing (start of the transition) and of impact.
    train_idx, test_idx : index arrays into the K strokes.
    dt : sampling step, s.
    """

    trajectories: list[np.ndarray]
    truth: list[np.ndarray]
    putter: np.ndarray
    distance: np.ndarray
    back_time: np.ndarray
    down_time: np.ndarray
    top_time: np.ndarray
    ratio: np.ndarray
    amplitude: np.ndarray
    follow: np.ndarray
    top_row: np.ndarray
    impact_row: np.ndarray
    train_idx: np.ndarray
    test_idx: np.ndarray
    dt: float

    def summary(self) -> dict[str, Any]:
        """JSON-ready description of the set (durations, tempo ratios, amplitudes, split)."""
        L = self.lengths
        dur = (L - 1) * self.dt

        def rng_of(v: np.ndarray) -> dict[str, float]:
            return {"min": float(v.min()), "max": float(v.max()), "mean": float(v.mean())}

        return {
            "n_train": int(len(self.train_idx)), "n_test": int(len(self.test_idx)), "dt": self.dt,
            "train_steps": L[self.train_idx].tolist(), "test_steps": L[self.test_idx].tolist(),
            "duration_s": rng_of(dur), "back_time_s": rng_of(self.back_time),
            "down_time_s": rng_of(self.down_time), "ratio": rng_of(self.ratio),
            "distance_m": rng_of(self.distance), "amplitude_m": rng_of(self.amplitude),
            "putter": self.putter.tolist(), "train_idx": self.train_idx.tolist(),
            "test_idx": self.test_idx.tolist(),
        }


def min_jerk(s: np.ndarray) -> np.ndarray:
    """Minimum-jerk blend 10 s^3 - 15 s^4 + 6 s^5 of s in [0, 1] (clipped), same shape as s."""
    s = np.clip(np.asarray(s, float), 0.0, 1.0)
    return s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)


def stroke(t: np.ndarray, *, back_time: float, top_time: float, down_time: float, follow_time: float,
           amplitude: float, follow: float, inside_radius: float, up_radius: float) -> np.ndarray:
    """Noise-free putter-head positions of one stroke at times t.

    Parameters
    ----------
    t : (T,) times from the start of the backswing, s.
    back_time : backswing duration (address to top), s.
    top_time : transition at the top, s: the head moves the last 1 % of the backswing amplitude.
    down_time : top to impact, s (when follow == amplitude; the forward blend is one minimum-jerk
        movement from -amplitude to +follow over down_time + follow_time).
    follow_time : impact to the end of the follow-through, s.
    amplitude, follow : backswing and follow-through amplitudes along x, m (> 0).
    inside_radius, up_radius : radii of the arcs of y and z, m.

    Returns
    -------
    (T, 3) positions x, y, z in m; x = 0 at address (the ball), negative on the backswing.
    """
    t = np.asarray(t, float)
    top = 0.99 * amplitude
    x = -top * min_jerk(t / back_time)
    in_top = t > back_time
    x = np.where(in_top, -top - (amplitude - top) * min_jerk((t - back_time) / top_time), x)
    t_fwd = back_time + top_time
    fwd = t > t_fwd
    x = np.where(fwd, -amplitude + (amplitude + follow) * min_jerk((t - t_fwd) / (down_time + follow_time)), x)
    y = -x * x / (2.0 * inside_radius)
    z = x * x / (2.0 * up_radius)
    return np.stack([x, y, z], axis=1)


def x_min_row(y: np.ndarray) -> int:
    """Row of the minimum of x (column 0) of a stroke (T, 3): the top of the backswing."""
    y = np.asarray(y, float)
    if y.ndim != 2 or y.shape[0] < 2:
        raise ShapeError(f"expected a (T, D) stroke with T >= 2, got shape {y.shape}")
    return int(np.argmin(y[:, 0]))


def _smooth_noise(t: np.ndarray, std: float, corr_time: float, rng: np.random.Generator) -> np.ndarray:
    """(T,) smooth Gaussian noise: white noise filtered by a Gaussian kernel, rescaled to ``std``."""
    if std == 0:
        return np.zeros(len(t))
    n = len(t)
    dt = t[1] - t[0] if n > 1 else 1.0
    k = np.arange(-int(3 * corr_time / dt), int(3 * corr_time / dt) + 1) * dt
    ker = np.exp(-0.5 * (k / corr_time) ** 2)
    w = np.convolve(rng.standard_normal(n + len(k) - 1), ker, mode="valid")
    return std * w / np.sqrt(np.sum(ker ** 2))


def make_putts(config: PuttingConfig | None = None, *, rng: int | np.random.Generator | None = 0
               ) -> PuttingSet:
    """Generate the putting data set.

    Parameters
    ----------
    config : the distribution; default :class:`PuttingConfig()` (4 putters x 10 strokes, 20 train).
    rng : int seed or Generator. Same seed, same strokes, bit for bit.

    Returns
    -------
    PuttingSet
    """
    cfg = config or PuttingConfig()
    g = as_rng(rng)
    P, S = cfg.n_putters, cfg.strokes_per_putter
    K = P * S
    p_back = np.maximum(cfg.back_time_mean + cfg.back_time_putter_std * g.standard_normal(P), 5 * cfg.dt)
    p_ratio = np.clip(cfg.ratio_mean + cfg.ratio_putter_std * g.standard_normal(P), cfg.ratio_min, cfg.ratio_max)
    putter = np.repeat(np.arange(P), S)
    distance = g.uniform(cfg.distance_min, cfg.distance_max, K)
    back = np.maximum(p_back[putter] * (1.0 + cfg.back_time_putt_rel_std * g.standard_normal(K)), 5 * cfg.dt)
    ratio = np.clip(p_ratio[putter] + cfg.ratio_putt_std * g.standard_normal(K), cfg.ratio_min, cfg.ratio_max)
    down = back / ratio
    amp = np.maximum((cfg.amp_offset + cfg.amp_per_m * distance) * (1.0 + cfg.amp_rel_std * g.standard_normal(K)),
                     0.01)
    follow = amp * g.uniform(cfg.follow_ratio_min, cfg.follow_ratio_max, K)
    traj, truth, top_row, impact_row = [], [], [], []
    for i in range(K):
        follow_time = cfg.follow_time_factor * down[i]
        total = back[i] + cfg.top_time + down[i] + follow_time
        n = int(round(total / cfg.dt)) + 1
        t = np.arange(n) * cfg.dt
        y = stroke(t, back_time=back[i], top_time=cfg.top_time, down_time=down[i], follow_time=follow_time,
                   amplitude=amp[i], follow=follow[i], inside_radius=cfg.inside_radius,
                   up_radius=cfg.up_radius)
        y[:, 1] += _smooth_noise(t, cfg.wobble_std, cfg.wobble_time, g)
        y[:, 2] += _smooth_noise(t, cfg.wobble_std, cfg.wobble_time, g)
        truth.append(y)
        traj.append(y + cfg.noise_std * g.standard_normal(y.shape))
        top_row.append(int(round(back[i] / cfg.dt)))
        after_top = (t > back[i]) & (y[:, 0] >= 0.0)
        impact_row.append(int(np.argmax(after_top)) if after_top.any() else n - 1)
    perm = g.permutation(K)
    tr, te = np.sort(perm[:cfg.n_train]), np.sort(perm[cfg.n_train:])
    return PuttingSet(traj, truth, putter, distance, back, down, np.full(K, cfg.top_time), ratio, amp, follow,
                      np.asarray(top_row), np.asarray(impact_row), tr, te, cfg.dt)
