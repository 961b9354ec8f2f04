"""The scripted human: wrist trajectories of a cup handover at different speeds and places.

Stands in for the paper's motion-capture recordings (Sec. IV-A.2: the human's left wrist, paths of
about 150 cm, different speeds and handover positions). A :class:`HumanMotion` is a noise-free,
deterministic description of one reach; :func:`sample_motion` draws one from a seeded generator and
:func:`observe` adds the measurement model (about 1 mm motion-capture noise and optional occlusion
gaps marked by NaN).

Geometry. The wrist moves along a gently curved path through a via point,

    p(s) = start + s (place - start) + 4 s (1 - s) bulge,      s in [0, 1],

a parabolic arc whose midpoint ``p(1/2)`` is the chord midpoint plus ``bulge`` (the via point).
``bulge`` is kept perpendicular to the chord, so the speed at mid-path equals the chord speed.

Timing. The path progress follows the minimum-jerk profile of Flash & Hogan (1985),
``s = 10 z^3 - 15 z^4 + 6 z^5``, of a phase ``z(t)``. For the ``"minjerk"`` profile the phase is
linear, ``z = t / duration`` (the paper's linear phase ``z = alpha t`` with ``alpha = 1 / duration``,
eq. 1). The two-phase profiles warp it, ``z = tau + c tau (tau - 1)`` with ``tau = t / duration``:
``"slow-fast"`` (``c > 0``: the phase rate grows from ``1 - c`` to ``1 + c``, so the movement starts
slow and ends fast) and ``"fast-slow"`` (``c < 0``), a phase velocity that changes over time as in
the multi-phase model of eq. (11). An optional pause (a stress test) stops the phase clock for
``pause_s`` seconds, with raised-cosine ramps so the wrist velocity stays continuous.

Frames and units: world frame, metres, seconds. ``place`` is the position of the **wrist** at the
handover (the quantity a motion-capture marker measures and the ProMP models); the cup's grasp point
is the wrist plus a constant offset (the hand does not rotate), see :func:`wrist_place_for_cup`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError, UnknownNameError
from handover_sim._rng import check_random_state
from handover_sim.geometry import minimum_jerk

__all__ = [
    "PROFILES",
    "DEFAULT_START",
    "HANDOVER_BOX",
    "HumanMotion",
    "Occlusion",
    "minimum_jerk",
    "sample_motion",
    "observe",
    "wrist_place_for_cup",
]

#: Names of the speed profiles.
PROFILES = ("minjerk", "slow-fast", "fast-slow")

#: Default wrist start (world, m): in front of the human's hip, far on +x of the robot; 2.35 m in x
#: makes the paths about 1.5 m long (the paper's 150 cm) to the places of HANDOVER_BOX.
DEFAULT_START = (2.35, 0.3, 0.95)

#: Box of handover places of the cup grasp point (world, m): rows x, y, z; columns low, high.
#: 30 x 30 x 20 cm in front of the robot (base at (0, 0, 0.75), facing +x). Nearer than x = 0.65 the
#: horizontal grasp needs joint 4 beyond its 120 degree limit (the elbow cannot fold that far).
HANDOVER_BOX = np.array([[0.65, 0.95], [-0.15, 0.15], [1.00, 1.20]])
HANDOVER_BOX.setflags(write=False)

#: Magnitude of the phase-rate change of the two-phase profiles: the rate runs from 0.5 to 1.5
#: (slow-fast) or from 1.5 to 0.5 (fast-slow), a 3x speed-up or slow-down over the movement.
WARP = 0.5

_RAMP_S = 0.2  # length of each raised-cosine ramp into and out of a pause (s)


def _vec3(name: str, value: Any) -> np.ndarray:
    a = np.array(value, dtype=float)  # a copy: never keep a reference to the caller's array
    if a.shape != (3,):
        raise ShapeError(f"{name} must have shape (3,), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name} must be finite, got {a}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True, eq=False)
class HumanMotion:
    """One scripted reach of the human's wrist, noise free.

    Parameters
    ----------
    place : array_like, shape (3,)
        Wrist position at the handover (world, m). Not the cup: see :func:`wrist_place_for_cup`.
    duration : float
        Time from the start to the arrival at ``place`` (s), pause excluded; > 0.
    profile : {"minjerk", "slow-fast", "fast-slow"}
        Speed profile (module docstring).
    start : array_like, shape (3,)
        Wrist position at t = 0 (world, m).
    bulge : array_like, shape (3,)
        Offset of the via point ``p(1/2)`` from the chord midpoint (m). Its component along the
        chord is removed, so the via point lies on the chord's perpendicular bisector plane.
    pause_at : float or None
        Phase in (0, 1) at which the human starts to pause (a stress test), or None.
    pause_s : float
        Length of the pause (s), >= 0. The movement ends at ``t_end = duration + pause_s``.
    """

    place: np.ndarray
    duration: float
    profile: str = "minjerk"
    start: np.ndarray = field(default=DEFAULT_START)
    bulge: np.ndarray = field(default=(0.0, 0.0, 0.0))
    pause_at: float | None = None
    pause_s: float = 0.0

    def __post_init__(self) -> None:
        place = _vec3("place", self.place)
        start = _vec3("start", self.start)
        chord = place - start
        if np.linalg.norm(chord) < 1e-6:
            raise InvalidInputError(f"place must differ from start, both are {place}")
        b_given = _vec3("bulge", self.bulge)
        u = chord / np.linalg.norm(chord)
        b = b_given
        b = b - (b @ u) * u
        b.setflags(write=False)
        duration = float(self.duration)
        if not np.isfinite(duration) or duration <= 0:
            raise InvalidInputError(f"duration must be a positive number of seconds, got {self.duration!r}")
        if self.profile not in PROFILES:
            raise UnknownNameError("speed profile", self.profile, PROFILES)
        pause_s = float(self.pause_s)
        if not np.isfinite(pause_s) or pause_s < 0:
            raise InvalidInputError(f"pause_s must be >= 0 seconds, got {self.pause_s!r}")
        pause_at = self.pause_at
        if pause_at is not None:
            pause_at = float(pause_at)
            if not 0.0 < pause_at < 1.0:
                raise InvalidInputError(f"pause_at must be a phase in (0, 1) or None, got {self.pause_at!r}")
        for name, value in (("place", place), ("start", start), ("bulge", b), ("duration", duration),
                            ("pause_s", pause_s), ("pause_at", pause_at)):
            object.__setattr__(self, name, value)
        # to_dict stores the bulge as given, not its projection: projecting a second time is not
        # exact in floating point, and a rebuilt motion must reproduce the wrist path bit for bit.
        object.__setattr__(self, "_bulge_given", b_given)

    # --- timing -------------------------------------------------------------------------------
    @property
    def t_end(self) -> float:
        """Time at which the wrist arrives at ``place`` (s): ``duration`` plus any pause."""
        return self.duration + (self.pause_s if self.pause_at is not None else 0.0)

    @property
    def warp(self) -> float:
        """The phase-warp coefficient ``c`` of the profile (0 for minimum jerk)."""
        return {"minjerk": 0.0, "slow-fast": WARP, "fast-slow": -WARP}[self.profile]

    def _clock(self, t: np.ndarray) -> np.ndarray:
        """Moving time (s): ``t`` minus the integral of the pause bump (C1, monotone)."""
        if self.pause_at is None or self.pause_s == 0.0:
            return t
        r = min(_RAMP_S, self.pause_s)
        plateau = self.pause_s - r  # the bump integrates to r/2 + plateau + r/2 = pause_s
        t1 = self.tau_to_time(self.pause_at)  # the ramp into the pause starts at this time
        t2, t3 = t1 + r, t1 + r + plateau
        u1 = np.clip((t - t1) / r, 0.0, 1.0)
        u2 = np.clip((t - t3) / r, 0.0, 1.0)
        bump = 0.5 * r * (u1 - np.sin(np.pi * u1) / np.pi)
        bump = bump + np.clip(t - t2, 0.0, plateau)
        bump = bump + 0.5 * r * (u2 + np.sin(np.pi * u2) / np.pi)
        return t - bump

    def tau_to_time(self, z: float) -> float:
        """Time (s, pause ignored) at which the phase reaches ``z``: inverts the warp."""
        c = self.warp
        if c == 0.0:
            return z * self.duration
        # z = tau + c tau (tau - 1)  <=>  c tau^2 + (1 - c) tau - z = 0, root in [0, 1]
        tau = (-(1.0 - c) + np.sqrt((1.0 - c) ** 2 + 4.0 * c * z)) / (2.0 * c)
        return float(tau) * self.duration

    def phase(self, t: Any) -> np.ndarray:
        """Phase ``z(t)`` in [0, 1]: the wrist is at ``path(minimum_jerk(z))``.

        ``z = t / duration`` for the minimum-jerk profile (eq. 1 with ``alpha = 1 / duration``),
        warped for the two-phase profiles, constant during a pause, 0 before the start and 1 after
        the arrival.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times (s) from the start of the movement.

        Returns
        -------
        ndarray, shape (N,)
        """
        t = np.asarray(t, dtype=float)
        tau = np.clip(self._clock(t) / self.duration, 0.0, 1.0)
        c = self.warp
        return tau + c * tau * (tau - 1.0)

    def progress(self, t: Any) -> np.ndarray:
        """Path progress ``s(t) = minimum_jerk(z(t))`` in [0, 1], shape (N,) for t of shape (N,)."""
        return minimum_jerk(self.phase(t))

    # --- geometry -----------------------------------------------------------------------------
    def path(self, s: Any) -> np.ndarray:
        """Wrist positions at path progress ``s``: (N, 3) for s of shape (N,)."""
        s = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)[:, None]
        return self.start + s * (self.place - self.start) + 4.0 * s * (1.0 - s) * self.bulge

    def wrist(self, t: Any) -> np.ndarray:
        """Noise-free wrist positions (world, m) at times ``t``.

        Parameters
        ----------
        t : array_like, shape (N,)
            Times (s) from the start; before 0 the wrist is at ``start``, after ``t_end`` at ``place``.

        Returns
        -------
        ndarray, shape (N, 3)
        """
        t = np.atleast_1d(np.asarray(t, dtype=float))
        if t.ndim != 1:
            raise ShapeError(f"t must be one-dimensional, got shape {t.shape}")
        return self.path(self.progress(t))

    @property
    def via(self) -> np.ndarray:
        """The via point ``p(1/2)`` (world, m), shape (3,)."""
        return self.path(np.array([0.5]))[0]

    def times(self, dt: float) -> np.ndarray:
        """Sample times ``k dt`` from 0 to ``t_end`` inclusive: shape (round(t_end / dt) + 1,)."""
        dt = float(dt)
        if not np.isfinite(dt) or dt <= 0:
            raise InvalidInputError(f"dt must be a positive number of seconds, got {dt!r}")
        n = int(round(self.t_end / dt))
        return np.arange(n + 1) * dt

    def path_length(self) -> float:
        """Arc length of the wrist path (m), by a fine polyline (error < 1e-6 m for gentle arcs)."""
        p = self.path(np.linspace(0.0, 1.0, 2001))
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())

    def peak_speed(self, dt: float = 0.001) -> float:
        """Largest wrist speed (m/s), by finite differences at ``dt``."""
        p = self.wrist(self.times(dt))
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).max() / dt)

    def to_dict(self) -> dict[str, Any]:
        """JSON-serialisable description (lists of floats); ``HumanMotion(**d)`` rebuilds it."""
        return {"place": self.place.tolist(), "duration": self.duration, "profile": self.profile,
                "start": self.start.tolist(), "bulge": self._bulge_given.tolist(),
                "pause_at": self.pause_at, "pause_s": self.pause_s}


def wrist_place_for_cup(cup_place: Any, cup_offset: Any) -> np.ndarray:
    """Wrist place that puts the cup grasp point at ``cup_place``.

    Parameters
    ----------
    cup_place : array_like, shape (3,)
        Wanted position of the cup grasp point (world, m).
    cup_offset : array_like, shape (3,)
        Cup grasp point minus wrist (world frame, m); constant because the hand only translates.

    Returns
    -------
    ndarray, shape (3,)
    """
    return _vec3("cup_place", cup_place) - _vec3("cup_offset", cup_offset)


def sample_motion(
    rng: Any,
    *,
    duration_range: tuple[float, float] = (2.0, 5.0),
    box: Sequence[Sequence[float]] = HANDOVER_BOX,
    profile: str = "minjerk",
    cup_offset: Any = (0.0, 0.0, 0.0),
    start: Any = DEFAULT_START,
    start_jitter: float = 0.02,
    bulge_up: tuple[float, float] = (0.06, 0.16),
    bulge_side: tuple[float, float] = (-0.08, 0.08),
) -> HumanMotion:
    """Draw one human reach.

    Parameters
    ----------
    rng : int or numpy.random.Generator
        Seed or generator; the only source of randomness.
    duration_range : (float, float)
        Duration drawn uniformly from [low, high] (s).
    box : ((xlo, xhi), (ylo, yhi), (zlo, zhi))
        Box (world, m) from which the **cup grasp point**'s handover place is drawn uniformly.
    profile : {"minjerk", "slow-fast", "fast-slow"}
        Speed profile.
    cup_offset : array_like, shape (3,)
        Cup grasp point minus wrist (world frame, m); the wrist place is the cup place minus it.
    start : array_like, shape (3,)
        Nominal wrist start (world, m).
    start_jitter : float
        Each start coordinate is moved by a uniform draw from [-start_jitter, start_jitter] (m).
    bulge_up, bulge_side : (float, float)
        Ranges (m) of the via point's upward (z) and sideways (y) offset from the chord midpoint.

    Returns
    -------
    HumanMotion
    """
    g = check_random_state(rng)
    lo, hi = (float(v) for v in duration_range)
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo <= hi):
        raise InvalidInputError(f"duration_range must be 0 < low <= high seconds, got {duration_range!r}")
    b = np.array(box, dtype=float)
    if b.shape != (3, 2) or not np.all(np.isfinite(b)) or np.any(b[:, 0] > b[:, 1]):
        raise ShapeError(f"box must be ((xlo, xhi), (ylo, yhi), (zlo, zhi)) with lo <= hi, got {box!r}")
    if profile not in PROFILES:
        raise UnknownNameError("speed profile", profile, PROFILES)
    if not np.isfinite(start_jitter) or start_jitter < 0:
        raise InvalidInputError(f"start_jitter must be >= 0 m, got {start_jitter!r}")
    # a fixed order of draws, so that the same seed gives the same motion bit for bit
    cup_place = b[:, 0] + (b[:, 1] - b[:, 0]) * g.random(3)
    duration = lo + (hi - lo) * g.random()
    s = _vec3("start", start) + start_jitter * (2.0 * g.random(3) - 1.0)
    bulge = np.array([0.0, g.uniform(*bulge_side), g.uniform(*bulge_up)])
    return HumanMotion(place=wrist_place_for_cup(cup_place, cup_offset), duration=duration,
                       profile=profile, start=s, bulge=bulge)


@dataclass(frozen=True)
class Occlusion:
    """Random occlusion gaps for :func:`observe`.

    Parameters
    ----------
    n_gaps : int
        Number of gaps (they may overlap), >= 0.
    min_len, max_len : int
        Gap lengths in rows, drawn uniformly from [min_len, max_len]; 1 <= min_len <= max_len.
    """

    n_gaps: int = 1
    min_len: int = 10
    max_len: int = 50

    def __post_init__(self) -> None:
        if int(self.n_gaps) != self.n_gaps or self.n_gaps < 0:
            raise InvalidInputError(f"n_gaps must be an integer >= 0, got {self.n_gaps!r}")
        if not (1 <= self.min_len <= self.max_len) or int(self.min_len) != self.min_len \
                or int(self.max_len) != self.max_len:
            raise InvalidInputError(
                f"gap lengths must be integers with 1 <= min_len <= max_len, got {self.min_len!r}, {self.max_len!r}")


def observe(
    wrist: Any,
    rng: Any,
    *,
    noise_std: float = 0.001,
    occlusion: Occlusion | Sequence[tuple[int, int]] | None = None,
) -> np.ndarray:
    """The motion-capture measurement of a wrist trajectory: a noisy copy with NaN gaps.

    Parameters
    ----------
    wrist : array_like, shape (T, 3)
        True wrist positions (m). Never modified.
    rng : int or numpy.random.Generator
        Seed or generator of the noise and of random gaps.
    noise_std : float
        Standard deviation of the i.i.d. Gaussian noise per coordinate (m), >= 0 (about 1 mm for
        marker-based motion capture).
    occlusion : Occlusion, sequence of (start, stop) row ranges, or None
        Rows to mark unobserved: random gaps, or explicit half-open ranges ``[start, stop)``.

    Returns
    -------
    ndarray, shape (T, 3)
        Measured positions; all three coordinates of an occluded row are NaN.
    """
    w = np.asarray(wrist, dtype=float)
    if w.ndim != 2 or w.shape[1] != 3:
        raise ShapeError(f"wrist must have shape (T, 3), got {w.shape}")
    if not np.isfinite(noise_std) or noise_std < 0:
        raise InvalidInputError(f"noise_std must be >= 0 m, got {noise_std!r}")
    g = check_random_state(rng)
    out = w + noise_std * g.standard_normal(w.shape)  # a new array: the caller's stays intact
    n = w.shape[0]
    if occlusion is None:
        return out
    if isinstance(occlusion, Occlusion):
        for _ in range(occlusion.n_gaps):
            length = int(g.integers(occlusion.min_len, occlusion.max_len + 1))
            i0 = int(g.integers(0, max(n - length, 0) + 1))
            out[i0:i0 + length] = np.nan
        return out
    for pair in occlusion:
        if len(pair) != 2:
            raise InvalidInputError(f"each occlusion range must be (start, stop), got {pair!r}")
        i0, i1 = (int(v) for v in pair)
        if not 0 <= i0 <= i1 <= n:
            raise InvalidInputError(f"occlusion range must satisfy 0 <= start <= stop <= {n}, got {pair!r}")
        out[i0:i1] = np.nan
    return out
