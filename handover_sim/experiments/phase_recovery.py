"""Demos drawn from a known ProMP with a two-parameter phase: the data of the MultiPhase EM's
recovery check (``scripts/phase_em_recovery.py``, ``tests/test_phase_em.py``).

w ~ N(mu_w, Sigma_w), alpha_i ~ N(MU_A, SIGMA_A), y = Psi(z_i(t)) w_i + eps (eq. 11), each demo cut
where its phase z_i reaches 1. The mean profile is linear (MU_A = (0.7, 0.7)): a warp common to all
demos is absorbed by mu_w and cannot be identified from trajectories, so only a data set whose mean
phase is the constant-rate one has a unique answer to compare with; the demos' own speed changes
(sd 0.1 per parameter, correlation -0.5: slow-fast against fast-slow) are identifiable.
"""

from __future__ import annotations

import numpy as np

from handover_sim.experiments.letters.common import as_rng
from handover_sim.promp import GaussianBasis, MultiPhase

__all__ = ["DT", "T_MAX", "WIDTH", "MU_A", "SD_A", "RHO_A", "SIGMA_A", "phase_model", "make_data"]

DT = 0.02  # sampling step, s
T_MAX = 2.2  # span of the phase basis, s
WIDTH = 0.3  # phase basis width, in units of T_MAX
MU_A = np.array([0.7, 0.7])  # mean phase parameters, 1/s
SD_A = np.array([0.10, 0.10])  # their standard deviations, 1/s
RHO_A = -0.5  # their correlation
SIGMA_A = np.diag(SD_A) @ np.array([[1.0, RHO_A], [RHO_A, 1.0]]) @ np.diag(SD_A)


def phase_model() -> MultiPhase:
    """The two-parameter phase (eq. 11) the demos are drawn with."""
    return MultiPhase(2, T_MAX, width=WIDTH)


def make_data(K: int, rng: int | np.random.Generator | None, *, n_basis: int = 10,
              noise_sd: float = 0.01) -> tuple[list[np.ndarray], np.ndarray]:
    """K demos with known phase parameters.

    Parameters
    ----------
    K : number of demos.
    rng : int seed or numpy Generator.
    n_basis : basis functions per DoF of the generating ProMP.
    noise_sd : observation noise standard deviation (units of the trajectories).

    Returns
    -------
    demos : list of K arrays (T_i, 2).
    alphas : (K, 2) the true phase parameters, 1/s.
    """
    g = as_rng(rng)
    basis, ph = GaussianBasis(n_basis), phase_model()
    c = np.linspace(0, 1, n_basis)
    mu_w = np.concatenate([np.sin(2 * np.pi * c), 0.8 * np.cos(3 * np.pi * c)])
    i = np.arange(n_basis)
    Kc = 0.05 ** 2 * np.exp(-0.5 * ((i[:, None] - i[None]) / 2.0) ** 2)
    Lw = np.linalg.cholesky(np.kron(np.eye(2), Kc) + 1e-8 * np.eye(2 * n_basis))
    La = np.linalg.cholesky(SIGMA_A)
    n_max = int(round(T_MAX / DT)) + 1
    demos, alphas = [], []
    while len(demos) < K:
        a = MU_A + La @ g.standard_normal(2)
        w = mu_w + Lw @ g.standard_normal(2 * n_basis)
        z = ph.z(a, n_max, DT)[0]
        hit = np.flatnonzero(z >= 1.0)
        if a.min() <= 0 or not hit.size:
            continue
        z = z[:hit[0] + 1]
        demos.append(basis(z) @ w.reshape(2, n_basis).T + noise_sd * g.standard_normal((z.size, 2)))
        alphas.append(a)
    return demos, np.array(alphas)
