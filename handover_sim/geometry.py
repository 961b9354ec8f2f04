"""Geometry helpers shared by the simulator and the policies: the SO(3) log and exp maps, minimum jerk.

Pure numpy (no simulator import), so the ProMP side and the MuJoCo side can both use them.
"""

from __future__ import annotations

import math

import numpy as np

from handover_sim.errors import InvalidInputError, ShapeError

__all__ = ["check_vector", "so3_log", "so3_exp", "minimum_jerk", "minimum_jerk_scalar"]


def check_vector(x: object, n: int, name: str) -> np.ndarray:
    """``x`` as a finite float array of shape (n,) (a copy), or a named error saying what arrived."""
    try:
        a = np.array(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InvalidInputError(f"{name}: expected a float array of shape ({n},), got {x!r}") from exc
    if a.shape != (n,):
        raise ShapeError(f"{name}: expected shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InvalidInputError(f"{name}: expected finite values, got {a}")
    return a


def so3_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle, rad), shape (3,), of a rotation matrix R (3, 3).

    Scalar math (it runs at the control rate); near a half turn, where sin(angle) ~ 0, the axis
    comes from R + I = 2 a a^T.
    """
    R = np.asarray(R, dtype=float)
    r = R.tolist()
    c = min(1.0, max(-1.0, (r[0][0] + r[1][1] + r[2][2] - 1.0) / 2.0))
    th = math.acos(c)
    v = np.array([r[2][1] - r[1][2], r[0][2] - r[2][0], r[1][0] - r[0][1]]) * 0.5  # sin(th) axis
    if th < 1e-6:
        return v
    if math.pi - th < 1e-4:
        B = R + np.eye(3)
        a = B[:, int(np.argmax(np.diag(B)))]
        a = a / np.linalg.norm(a)
        return th * (a if a @ v >= 0 else -a)
    return v * (th / math.sin(th))


def so3_exp(w: np.ndarray) -> np.ndarray:
    """The rotation matrix (3, 3) of a rotation vector ``w`` (3,), rad (Rodrigues' formula): the
    inverse of :func:`so3_log` for angles below a half turn."""
    w = np.asarray(w, dtype=float)
    th = math.sqrt(float(w @ w))
    a, b, c = w.tolist()  # Python floats: the same values, a cheaper matrix build
    K = np.array([[0.0, -c, b], [c, 0.0, -a], [-b, a, 0.0]])
    if th < 1e-9:
        return np.eye(3) + K
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / th**2) * (K @ K)


def minimum_jerk(z: np.ndarray) -> np.ndarray:
    """Minimum-jerk progress ``10 z^3 - 15 z^4 + 6 z^5`` (Flash & Hogan 1985).

    Parameters
    ----------
    z : ndarray, shape (N,)
        Phase, clipped to [0, 1].

    Returns
    -------
    ndarray, shape (N,)
        Progress in [0, 1], with zero velocity and acceleration at both ends.
    """
    z = np.clip(np.asarray(z, dtype=float), 0.0, 1.0)
    return z**3 * (10.0 + z * (-15.0 + 6.0 * z))


def minimum_jerk_scalar(s: float) -> float:
    """:func:`minimum_jerk` of one float ``s`` in [0, 1], in scalar math for the control loop (the
    same polynomial evaluated in another order: the two agree to rounding, not bit for bit)."""
    return s * s * s * (10 - 15 * s + 6 * s * s)
