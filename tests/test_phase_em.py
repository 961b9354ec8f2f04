"""The MultiPhase EM (eq. 12-18) recovers known phase parameters from 30 demos.

Data: a known ProMP with a two-parameter phase (eq. 11, basis width 0.3 t_max): w ~ N(mu_w,
Sigma_w), alpha_i ~ N(mu_alpha, Sigma_alpha), each demo cut where its phase reaches 1. The mean
profile is linear (mu_alpha = (0.7, 0.7)): a warp common to all demos is absorbed by mu_w and
cannot be identified from trajectories, so only a data set whose mean phase is the constant-rate
one has a unique answer to compare with; the demos' own speed changes (sd 0.1 per parameter,
correlation -0.5: slow-fast against fast-slow) are identifiable.

Tolerances from the sample size K = 30 (three standard errors):
- mu_alpha: SE = sd / sqrt(K) = 0.018 per component -> 0.055;
- variances: SE(s^2) / sigma^2 = sqrt(2 / (K - 1)) = 0.263 -> the ratio of the fitted to the true
  variance in [1 - 0.79, 1 + 0.79];
- correlation: SE(r) ~ (1 - rho^2) / sqrt(K) = 0.137 -> |r - rho| < 0.41;
- per-demo alphas: the root-mean-square error below half the population sd (0.05, i.e. the
  estimate explains at least 3/4 of alpha's variance) and below half the error of the constant
  rates 1 / T_i a linear phase gives (0.087 here).
"""

import numpy as np
import pytest

from handover_sim.promp import GaussianBasis, MultiPhase, ProMP

DT, T_MAX, WIDTH, K = 0.02, 2.2, 0.3, 30
MU_A = np.array([0.7, 0.7])
SD_A, RHO = 0.1, -0.5
SIGMA_A = SD_A ** 2 * np.array([[1.0, RHO], [RHO, 1.0]])


def make_data(seed, n_basis=10, noise_sd=0.01):
    g = np.random.default_rng(seed)
    basis, ph = GaussianBasis(n_basis), MultiPhase(2, T_MAX, width=WIDTH)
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


def fit(demos, **kw):
    return ProMP(2, n_basis=10, phase=MultiPhase(2, T_MAX, width=WIDTH), **kw).fit(demos, DT, rng=0)


@pytest.mark.slow
def test_multiphase_em_recovers_known_phase_parameters():
    demos, A = make_data(0)
    m = fit(demos)  # the defaults: S = 20 phase samples, alpha_init_spread 0.3
    const = np.array([np.full(2, 1.0 / ((len(y) - 1) * DT)) for y in demos])
    err = np.sqrt(np.mean((m.alphas_ - A) ** 2))
    err_const = np.sqrt(np.mean((const - A) ** 2))
    assert err < 0.5 * SD_A and err < 0.5 * err_const, (err, err_const)
    assert np.all(np.abs(m.mu_alpha_ - MU_A) < 3 * SD_A / np.sqrt(K)), m.mu_alpha_
    ratio = np.diag(m.Sigma_alpha_) / SD_A ** 2
    assert np.all(np.abs(ratio - 1) < 3 * np.sqrt(2 / (K - 1))), ratio
    sd = np.sqrt(np.diag(m.Sigma_alpha_))
    r = m.Sigma_alpha_[0, 1] / (sd[0] * sd[1])
    assert abs(r - RHO) < 3 * (1 - RHO ** 2) / np.sqrt(K), r


@pytest.mark.slow
def test_the_previous_sampling_em_misses_them():
    """The same checks fail for the previous default (samples around each demo's posterior mean
    scaled by Sigma_alpha, constant-rate start): so the test above can fail."""
    demos, A = make_data(0)
    m = ProMP(2, n_basis=10, phase=MultiPhase(2, T_MAX, width=WIDTH),
              phase_proposal="posterior").fit(demos, DT, rng=0, max_iter=30)
    err = np.sqrt(np.mean((m.alphas_ - A) ** 2))
    sd = np.sqrt(np.diag(m.Sigma_alpha_))
    r = m.Sigma_alpha_[0, 1] / (sd[0] * sd[1])
    assert err > 0.5 * SD_A or abs(r - RHO) > 3 * (1 - RHO ** 2) / np.sqrt(K)
