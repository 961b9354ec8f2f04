"""The MultiPhase EM (eq. 12-18) recovers known phase parameters from 30 demos.

Data: `handover_sim.experiments.phase_recovery.make_data` (a known ProMP with a two-parameter phase,
eq. 11; its docstring says why the mean profile is linear).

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

from handover_sim.experiments import phase_recovery
from handover_sim.experiments.phase_recovery import DT, MU_A, make_data, phase_model
from handover_sim.promp import ProMP

K = 30
SD_A, RHO = float(phase_recovery.SD_A[0]), phase_recovery.RHO_A  # the same sd for both parameters


def fit(demos, **kw):
    return ProMP(2, n_basis=10, phase=phase_model(), **kw).fit(demos, DT, rng=0)


@pytest.mark.slow
def test_multiphase_em_recovers_known_phase_parameters():
    demos, A = make_data(K, 0)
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
    demos, A = make_data(K, 0)
    m = ProMP(2, n_basis=10, phase=phase_model(),
              phase_proposal="posterior").fit(demos, DT, rng=0, max_iter=30)
    err = np.sqrt(np.mean((m.alphas_ - A) ** 2))
    sd = np.sqrt(np.diag(m.Sigma_alpha_))
    r = m.Sigma_alpha_[0, 1] / (sd[0] * sd[1])
    assert err > 0.5 * SD_A or abs(r - RHO) > 3 * (1 - RHO ** 2) / np.sqrt(K)
