"""Normalized Gaussian basis functions over the phase z in [0, 1] (paper, footnote 1 and eq. 4)."""

from __future__ import annotations

import numpy as np

from handover_sim.errors import InvalidInputError

__all__ = ["GaussianBasis"]


class GaussianBasis:
    """N normalized Gaussian basis functions with centres evenly spaced over [0, 1].

    psi_n(z) = b_n(z) / sum_m b_m(z),  b_n(z) = exp(-(z - c_n)^2 / (2 h^2)),  c_n = n / (N - 1).

    Parameters
    ----------
    n_basis : int
        Number N of basis functions per DoF (>= 2).
    width : float, optional
        Standard deviation h of each Gaussian in phase units. Default: the centre spacing
        1 / (N - 1), which gives smooth, well-overlapping features.
    """

    def __init__(self, n_basis: int, *, width: float | None = None):
        if not isinstance(n_basis, (int, np.integer)) or n_basis < 2:
            raise InvalidInputError(f"n_basis must be an int >= 2, got {n_basis!r}")
        self.n_basis = int(n_basis)
        self.centers = np.linspace(0.0, 1.0, self.n_basis)
        if width is None:
            width = 1.0 / (self.n_basis - 1)
        width = float(width)
        if not np.isfinite(width) or width <= 0:
            raise InvalidInputError(f"basis width must be a finite float > 0, got {width!r}")
        self.width = width

    def __call__(self, z) -> np.ndarray:
        """Evaluate the basis.

        Parameters
        ----------
        z : array_like, shape (...)
            Phase values (normally in [0, 1]).

        Returns
        -------
        ndarray, shape (..., N)
            Normalized features; each row sums to 1.
        """
        z = np.asarray(z, dtype=float)
        # -0.5 ((z - c) / h)^2, in place (one array for all the steps)
        e = np.subtract(z[..., None], self.centers)
        e /= self.width
        np.square(e, out=e)
        e *= -0.5
        e -= e.max(axis=-1, keepdims=True)  # stable normalisation (log-sum-exp style)
        np.exp(e, out=e)
        e /= e.sum(axis=-1, keepdims=True)
        return e

    def __repr__(self) -> str:
        return f"GaussianBasis(n_basis={self.n_basis}, width={self.width:.6g})"
