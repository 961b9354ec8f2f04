"""Phase models: z(t) in [0, 1] as a function of time and phase parameters alpha.

`LinearPhase`: z(t) = alpha t, alpha = 1 / T (eq. 1 with Z = 1).
`MultiPhase`: zdot(t) = phi(t)^T alpha, Euler-integrated from z(0) = 0, held at 1 once reached (eq. 11).

Both expose the same small interface used by learning and inference:
``n_params``, ``alpha_from_demo(n_steps, dt) -> (P,)``, ``z(alphas, n_steps, dt) -> (S, n_steps)``,
``durations(alphas, dt) -> (S,)``, ``max_steps(dt, fallback)``, ``to_dict()``.
"""

from __future__ import annotations

import numpy as np

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.promp.basis import GaussianBasis

__all__ = ["LinearPhase", "MultiPhase", "AcceleratingPhase", "phase_from_dict", "FWHM_WIDTH"]

# std of a Gaussian whose full width at half maximum is 1: 1 / (2 sqrt(2 ln 2))
FWHM_WIDTH = 1.0 / (2.0 * np.sqrt(2.0 * np.log(2.0)))


def _check_alphas(alphas, n_params: int) -> np.ndarray:
    a = np.asarray(alphas, dtype=float)
    if a.ndim == 0:
        a = a.reshape(1, 1)
    elif a.ndim == 1:
        a = a.reshape(1, -1) if a.shape[0] == n_params else a.reshape(-1, 1)
    if a.ndim != 2 or a.shape[1] != n_params:
        raise InvalidInputError(f"phase parameters must have shape (S, {n_params}), got {np.shape(alphas)}")
    return a


class LinearPhase:
    """z(t) = min(alpha t, 1); one parameter alpha = 1 / duration (eq. 1, Z = 1).

    Parameters
    ----------
    t_max : float, optional
        Longest duration (s) the model allows; observations longer than this are refused and
        sampled alphas are clipped to >= 1 / t_max. Default: twice the longest training demo.
    """

    n_params = 1

    def __init__(self, *, t_max: float | None = None):
        if t_max is not None and (not np.isfinite(t_max) or t_max <= 0):
            raise InvalidInputError(f"t_max must be a finite float > 0 s, got {t_max!r}")
        self.t_max = None if t_max is None else float(t_max)

    def alpha_from_demo(self, n_steps: int, dt: float) -> np.ndarray:
        """alpha_i = 1 / T_i with T_i = (n_steps - 1) dt, so the last row has z = 1 (eq. 1)."""
        return np.array([1.0 / ((n_steps - 1) * dt)])

    def z(self, alphas, n_steps: int, dt: float) -> np.ndarray:
        """Phase on the grid k dt, k = 0..n_steps-1: shape (S, n_steps), z = min(alpha k dt, 1)."""
        a = _check_alphas(alphas, 1)
        t = np.arange(n_steps) * dt
        return np.clip(a[:, :1] * t[None, :], 0.0, 1.0)

    def durations(self, alphas, dt: float) -> np.ndarray:
        """Duration 1 / alpha (s), shape (S,)."""
        a = _check_alphas(alphas, 1)[:, 0]
        with np.errstate(divide="ignore"):
            return np.where(a > 0, 1.0 / np.maximum(a, 1e-300), np.inf)

    def clip_samples(self, alphas: np.ndarray, t_max: float) -> np.ndarray:
        """Sampled alphas below 1 / t_max (too slow or negative) are raised to 1 / t_max."""
        return np.maximum(alphas, 1.0 / t_max)

    def to_dict(self) -> dict:
        return {"kind": "linear", "t_max": self.t_max}

    def __repr__(self) -> str:
        return f"LinearPhase(t_max={self.t_max})"


class AcceleratingPhase:
    """z(t) = a t + b t^2 while it rises, held at its largest value after, clipped to [0, 1]: a
    phase whose speed zdot = a + 2 b t changes linearly in time (the multi-parameter phase of
    eq. 11 with the polynomial features phi(t) = (1, 2 t), alpha = (a, b); b = 0 is eq. 1).

    Not learned: the training demonstrations are at one speed each, so their b would all be 0.
    The phase samples come from the caller (``ProMP.online_phase``), for example around a fit
    to a tracked phase.

    Parameters
    ----------
    t_max : float
        Longest duration (s): a sample whose phase has not reached 1 by then is held there.
    """

    n_params = 2

    def __init__(self, *, t_max: float):
        if not np.isfinite(t_max) or t_max <= 0:
            raise InvalidInputError(f"t_max must be a finite float > 0 s, got {t_max!r}")
        self.t_max = float(t_max)

    def _stop(self, a: np.ndarray) -> np.ndarray:
        """Time (s) from which a sample's phase stands still: its vertex (b < 0) or t_max."""
        with np.errstate(divide="ignore", invalid="ignore"):
            top = np.where(a[:, 1] < 0, -a[:, 0] / (2.0 * np.minimum(a[:, 1], -1e-300)), np.inf)
        return np.minimum(np.maximum(top, 0.0), self.t_max)

    def z(self, alphas, n_steps: int, dt: float) -> np.ndarray:
        """Phase on the grid k dt, k = 0..n_steps-1: shape (S, n_steps)."""
        a = _check_alphas(alphas, 2)
        t = np.minimum(np.arange(n_steps)[None, :] * dt, self._stop(a)[:, None])
        return np.clip(a[:, :1] * t + a[:, 1:] * t * t, 0.0, 1.0)

    def durations(self, alphas, dt: float) -> np.ndarray:
        """Time (s) at which the phase reaches 1, or stands still below it, shape (S,)."""
        a = _check_alphas(alphas, 2)
        stop = self._stop(a)
        A, B = a[:, 0], a[:, 1]
        with np.errstate(divide="ignore", invalid="ignore"):
            disc = A * A + 4.0 * B
            root = np.where(np.abs(B) > 1e-12, (-A + np.sqrt(np.maximum(disc, 0.0))) / (2.0 * B),
                            1.0 / np.maximum(A, 1e-300))
        reach = (disc >= 0) & np.isfinite(root) & (root >= 0)
        return np.where(reach, np.minimum(root, stop), stop)

    def clip_samples(self, alphas: np.ndarray, t_max: float) -> np.ndarray:
        """Initial speeds a below 1 / t_max are raised to 1 / t_max."""
        a = np.array(alphas, dtype=float)
        a[:, 0] = np.maximum(a[:, 0], 1.0 / t_max)
        return a

    def __repr__(self) -> str:
        return f"AcceleratingPhase(t_max={self.t_max})"


class MultiPhase:
    """zdot(t) = phi(t)^T alpha with P normalized Gaussians phi over [0, t_max] (eq. 11).

    z(0) = 0, z(k+1) = z(k) + dt zdot(k dt); once z reaches 1 it stays at 1. Negative rates are
    allowed by the model but z is clipped to [0, 1].

    Parameters
    ----------
    n_params : int
        Number P of phase parameters (>= 2; use LinearPhase for one).
    t_max : float
        Time limit (s) of every movement; longer observations are refused.
    width : float, optional
        Std of the time basis in units of ``span`` (default: centre spacing 1 / (P - 1)).
    span : float, optional
        Time (s) over which the P centres are spread evenly, c_p = p span / (P - 1), p = 0..P-1
        (default: t_max). After ``span`` the last function dominates, so zdot tends to alpha_P.
        A span and width set from the training movements' durations make the P functions
        differ across one movement (see `MultiPhase.for_durations`).
    """

    def __init__(self, n_params: int, t_max: float, *, width: float | None = None,
                 span: float | None = None):
        if not isinstance(n_params, (int, np.integer)) or n_params < 2:
            raise InvalidInputError(f"MultiPhase needs n_params >= 2 (int), got {n_params!r}")
        if t_max is None or not np.isfinite(t_max) or t_max <= 0:
            raise InvalidInputError(f"t_max must be a finite float > 0 s, got {t_max!r}")
        if span is not None and (isinstance(span, bool) or not np.isfinite(span) or span <= 0):
            raise InvalidInputError(f"span must be None or a finite float > 0 s, got {span!r}")
        self.n_params = int(n_params)
        self.t_max = float(t_max)
        self._basis = GaussianBasis(self.n_params, width=width)  # validates width
        self.width = None if width is None else float(width)
        self.span = None if span is None else float(span)

    @classmethod
    def for_durations(cls, n_params: int, durations, *, t_max: float | None = None,
                      t_max_factor: float = 2.0, width: float | None = None) -> "MultiPhase":
        """A MultiPhase whose time basis spans the typical movement of ``durations``.

        The centres are spread evenly over [0, mean duration] (the first at the start, the last at
        the end of the mean movement) and each Gaussian's full width at half maximum equals the
        centre spacing (std = spacing / (2 sqrt(2 ln 2))), so neighbouring functions cross at half
        height between their centres and each dominates its own part of the movement.

        Parameters
        ----------
        n_params : int, number P of phase parameters (>= 2).
        durations : (K,) array_like, durations (s) of the training movements, all > 0.
        t_max : float, optional, time limit (s); default ``t_max_factor`` x the longest duration.
        t_max_factor : float, >= 1, see ``t_max``.
        width : float, optional, std of each Gaussian in units of the span (the mean duration);
            default the half-maximum rule above, ``FWHM_WIDTH / (P - 1)``.
        """
        d = np.asarray(durations, dtype=float).ravel()
        if d.size == 0 or not np.all(np.isfinite(d)) or np.any(d <= 0):
            raise InvalidInputError(f"durations must be a non-empty array of finite values > 0 s, got {durations!r}")
        if not np.isfinite(t_max_factor) or t_max_factor < 1:
            raise InvalidInputError(f"t_max_factor must be a finite float >= 1, got {t_max_factor!r}")
        if not isinstance(n_params, (int, np.integer)) or n_params < 2:
            raise InvalidInputError(f"MultiPhase needs n_params >= 2 (int), got {n_params!r}")
        width = FWHM_WIDTH / (int(n_params) - 1) if width is None else width
        return cls(n_params, t_max_factor * float(d.max()) if t_max is None else t_max,
                   width=width, span=float(d.mean()))

    def phi(self, t) -> np.ndarray:
        """Time basis phi(t), shape (..., P)."""
        return self._basis(np.asarray(t, dtype=float) / (self.t_max if self.span is None else self.span))

    def alpha_from_demo(self, n_steps: int, dt: float) -> np.ndarray:
        """Constant rate 1 / T_i on every parameter (normalized basis: zdot = 1 / T_i)."""
        return np.full(self.n_params, 1.0 / ((n_steps - 1) * dt))

    def z(self, alphas, n_steps: int, dt: float) -> np.ndarray:
        """Euler-integrated phase, shape (S, n_steps) (eq. 11 and the integration below it)."""
        a = _check_alphas(alphas, self.n_params)
        zdot = self.phi(np.arange(max(n_steps - 1, 0)) * dt) @ a.T  # (n-1, S)
        z = np.zeros((a.shape[0], n_steps))
        if n_steps > 1:
            z[:, 1:] = np.cumsum(dt * zdot.T, axis=1)
        reached = np.maximum.accumulate(z >= 1.0, axis=1)  # held at 1 once reached
        z[reached] = 1.0
        return np.clip(z, 0.0, 1.0)

    def durations(self, alphas, dt: float) -> np.ndarray:
        """Time (s) at which z reaches 1 (linear interpolation between steps); t_max if never."""
        a = _check_alphas(alphas, self.n_params)
        n = int(np.floor(self.t_max / dt + 1e-9)) + 1
        zdot = self.phi(np.arange(n - 1) * dt) @ a.T
        z = np.concatenate([np.zeros((a.shape[0], 1)), np.cumsum(dt * zdot.T, axis=1)], axis=1)
        out = np.full(a.shape[0], self.t_max)
        for s in range(a.shape[0]):
            k = np.flatnonzero(z[s] >= 1.0)
            if k.size:
                k = k[0]
                frac = (1.0 - z[s, k - 1]) / (z[s, k] - z[s, k - 1])
                out[s] = (k - 1 + frac) * dt
        return out

    def clip_samples(self, alphas: np.ndarray, t_max: float) -> np.ndarray:
        return alphas

    def to_dict(self) -> dict:
        return {"kind": "multi", "n_params": self.n_params, "t_max": self.t_max, "width": self.width,
                "span": self.span}

    def __repr__(self) -> str:
        return f"MultiPhase(n_params={self.n_params}, t_max={self.t_max}, width={self.width}, span={self.span})"


def phase_from_dict(d: dict):
    """Inverse of `to_dict`."""
    kind = d.get("kind")
    if kind == "linear":
        return LinearPhase(t_max=d.get("t_max"))
    if kind == "multi":
        return MultiPhase(int(d["n_params"]), float(d["t_max"]), width=d.get("width"), span=d.get("span"))
    raise UnknownNameError("phase kind", kind, ["linear", "multi"])
