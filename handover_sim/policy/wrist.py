"""The observed wrist of one episode: rows so far, displacement, and the cup estimate from them."""

from __future__ import annotations

import math

import numpy as np

__all__ = ["window_length", "WristHistory", "MotionStart"]


def window_length(wrist: np.ndarray, distance: float) -> int | None:
    """Number of rows until the wrist is ``distance`` (m) from its first observed position.

    Parameters
    ----------
    wrist : ndarray, shape (T, 3)
        Observed wrist positions, NaN rows allowed.
    distance : float
        Displacement from the first observed row, m.

    Returns
    -------
    int or None
        The smallest m such that row m-1 is at least ``distance`` away, or None if never.
    """
    ok = np.all(np.isfinite(wrist), axis=1)
    if not ok.any():
        return None
    p0 = wrist[np.argmax(ok)]
    d = np.linalg.norm(wrist - p0, axis=1)
    hit = np.nonzero(ok & (d >= distance))[0]
    return int(hit[0]) + 1 if hit.size else None


class WristHistory:
    """The wrist rows observed so far in an episode (NaN rows: occluded), O(1) work per row.

    Parameters
    ----------
    rows : sequence of ndarray (3,), optional
        Rows observed before (each is kept as given, not copied).
    """

    def __init__(self, rows=()):
        self.rows: list[np.ndarray] = []
        self.n_finite = 0  # finite coordinates observed so far
        self._p0: np.ndarray | None = None  # first fully observed row
        self._max_disp = 0.0  # largest displacement from it so far, m
        self._reached: dict[float, int] = {}  # distance -> rows observed when first reached
        for y in rows:
            self.append(y)

    def __len__(self) -> int:
        return len(self.rows)

    def append(self, y: np.ndarray) -> None:
        """Add one observed row (3,), m (NaN where occluded)."""
        self.rows.append(y)
        if math.isfinite(float(y.sum())):  # the common row: every coordinate finite, one test
            self.n_finite += y.size
            if self._p0 is None:
                self._p0 = y
            self._max_disp = max(self._max_disp, float(np.linalg.norm(y - self._p0)))
            return
        finite = np.isfinite(y)
        self.n_finite += int(finite.sum())
        if finite.all():
            if self._p0 is None:
                self._p0 = y
            self._max_disp = max(self._max_disp, float(np.linalg.norm(y - self._p0)))

    def array(self) -> np.ndarray:
        """All rows so far, shape (T, 3)."""
        return np.asarray(self.rows)

    def displacement_reached(self, distance: float) -> int | None:
        """Rows observed when the wrist first was ``distance`` (m) from its first observed position
        (as :func:`window_length` of all rows so far), or None."""
        if distance not in self._reached and self._max_disp >= distance:
            self._reached[distance] = len(self.rows)
        return self._reached.get(distance)

    def latest(self) -> np.ndarray | None:
        """The newest row if it was observed (finite), else None."""
        if not self.rows:
            return None
        y = self.rows[-1]
        return y if math.isfinite(float(y.sum())) else None

    def cup_estimate(self, cup_offset: np.ndarray, *, window: int = 10) -> np.ndarray | None:
        """Cup position (3,), m: the mean of the last ``window`` observed rows plus ``cup_offset``.

        Near the handover the wrist is almost still, and averaging divides the sensor noise by
        about sqrt(window). None if none of those rows was observed.
        """
        rows = np.array(self.rows[-window:])
        ok = np.isfinite(rows.sum(axis=1))  # rows without NaN were observed
        if ok.all():
            return rows.mean(axis=0) + cup_offset
        if not ok.any():
            return None
        return rows[ok].mean(axis=0) + cup_offset


class MotionStart:
    """Has the person started to move? The mean of the last ``window`` finite wrist rows lies at
    least ``distance`` (m) from the mean of the first ``window`` (row means, so that sensor noise
    alone does not start a movement). One per episode; each history row is scanned once.

    Parameters
    ----------
    distance : float
        Displacement of the windowed mean that counts as a start (m).
    window : int
        Rows averaged at each end.
    """

    def __init__(self, *, distance: float, window: int):
        self.distance = float(distance)
        self.window = int(window)
        self._ref = None  # mean of the first observed rows, m
        self._rows: list[np.ndarray] = []  # finite rows seen so far
        self._scanned = 0  # rows of the history looked at for them

    def reached(self, wrist: "WristHistory") -> bool:
        """True once the windowed displacement reaches ``distance``."""
        for y in wrist.rows[self._scanned:]:
            if math.isfinite(float(y.sum())):
                self._rows.append(y)
        self._scanned = len(wrist)
        w = self.window
        if len(self._rows) < 2 * w:
            return False
        if self._ref is None:
            self._ref = np.mean(self._rows[:w], axis=0)
        return float(np.linalg.norm(np.mean(self._rows[-w:], axis=0) - self._ref)) >= self.distance
