"""ProMP core, statistical behaviour on data drawn from known ProMPs (seeded; tolerances explained)."""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import oracle_promp as O  # noqa: E402

from handover_sim.promp import ProMP  # noqa: E402

DT = 0.01


def grid_basis(D, N, n=100):
    return np.kron(np.eye(D), O.basis(np.linspace(0, 1, n), N))


def test_known_promp_is_recovered_by_em_and_lstsq():
    rng = np.random.default_rng(0)
    D, N, K = 2, 8, 100
    mu, Sigma = O.smooth_prior(rng, D, N)
    noise = np.array([1e-3, 4e-3])
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=rng.uniform(1, 2, K),
                              dt=0.02, N=N)
    B = grid_basis(D, N)
    v_true = np.diag(B @ Sigma @ B.T)
    for method in ("em", "lstsq"):
        m = ProMP(D, n_basis=N).fit(demos, 0.02, method=method, calibrate=False)
        # mean trajectory: the sample mean of K draws has std sqrt(v / K); 4 of those bounds the
        # error at every grid point with margin (100 correlated points, ~10 independent)
        err = np.abs(B @ (m.mu_w_ - mu))
        assert np.all(err < 4 * np.sqrt(v_true / K) + 1e-3), method
        # trajectory variance averaged over the grid: a sample variance of K draws has relative
        # std sqrt(2 / K) = 0.14; allow 3 of those (the cov prior adds ~1 / (K + 1) on top)
        v = np.diag(B @ m.Sigma_w_ @ B.T)
        assert abs(np.mean(v) / np.mean(v_true) - 1) < 3 * np.sqrt(2 / K), method
        # noise: ~7500 residuals per DoF, so a variance estimate has relative std sqrt(2 / 7500)
        # = 0.016; 5% is 3 of those (lstsq divides by n - N per demo to be unbiased)
        assert np.all(np.abs(m.noise_var_ / noise - 1) < 0.05), method


def _gapped_letters(seed):
    """Paper Sec. IV-B: demos of 355-1129 steps with 16-51% removed as one segment."""
    rng = np.random.default_rng(seed)
    D, N, K = 2, 20, 20
    mu, Sigma = O.smooth_prior(rng, D, N)
    noise = np.full(D, 1e-4)
    durations = rng.uniform(3.55, 11.29, K)
    full, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=durations, dt=DT, N=N)
    gapped, gaps = [], []
    for Y in full:
        n = Y.shape[0]
        L = int(rng.uniform(0.16, 0.51) * n)
        a = int(rng.integers(0, n - L))
        G = Y.copy()
        G[a:a + L] = np.nan
        gapped.append(G)
        gaps.append((a, L))
    return full, gapped, gaps, mu, D, N


def test_em_reconstructs_missing_segments_better_than_lstsq():
    full, gapped, gaps, mu, D, N = _gapped_letters(1)
    rms = {}
    mean_err = {}
    for method in ("em", "lstsq"):
        m = ProMP(D, n_basis=N).fit(gapped, DT, method=method, calibrate=False)
        errs = []
        for i, (Y, F, (a, L)) in enumerate(zip(gapped, full, gaps)):
            p = m.predict(Y, DT, alpha=m.alphas_[i], horizon=Y.shape[0])  # time-aligned, eq. (12)-(13)
            errs.append(np.sqrt(np.mean((p.mean[a:a + L] - F[a:a + L]) ** 2)))
        rms[method] = np.mean(errs)
        B = grid_basis(D, N, 200)
        mean_err[method] = np.sqrt(np.mean((B @ (m.mu_w_ - mu)) ** 2))
    # the paper's Fig. 9-10 effect. Measured here: EM ~0.02 vs lstsq ~0.2 (ridge weights under a
    # gap fall toward 0); a factor 3 is demanded, far from both the noise level and the measured 10x
    assert rms["em"] < rms["lstsq"] / 3
    assert mean_err["em"] < mean_err["lstsq"]


def test_phase_posterior_locates_and_sharpens():
    rng = np.random.default_rng(2)
    D, N = 2, 20
    mu, Sigma = O.smooth_prior(rng, D, N)
    noise = np.full(D, 1e-4)
    durations = rng.uniform(2, 4, 40)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=durations, dt=DT, N=N)
    m = ProMP(D, n_basis=N).fit(demos[:20], DT, method="lstsq", calibrate=False)  # paper Sec. IV-A.1: regression
    fractions = (0.1, 0.2, 0.4, 0.6)
    within = []
    spread = {f: [] for f in fractions}
    for i in range(20, 40):
        Y = demos[i]
        a_true = 1.0 / ((Y.shape[0] - 1) * DT)
        for f in fractions:
            p = m.predict(Y[:int(f * Y.shape[0])], DT, n_samples=50, rng=i)  # 50 samples as in the paper
            a = p.phase_samples[:, 0]
            spread[f].append(np.sqrt(p.weights @ (a - p.alpha_mean[0]) ** 2))
            if f == 0.4:
                within.append(abs(p.alpha_mean[0] / a_true - 1) < 0.05)
    # "most" test movements: at least 16 of 20 (measured: 20 of 20)
    assert np.sum(within) >= 16
    # Fig. 3: the posterior over alpha narrows as more is observed (mean std over the 20 tests)
    s = [np.mean(spread[f]) for f in fractions]
    assert all(s[k + 1] < s[k] for k in range(len(s) - 1)), s


def test_predictive_band_is_honest_with_fewer_demos_than_weights():
    # handover-like: K = 21 demos, D N = 6 * 20 = 120 weights (K < D N); the held-out movements'
    # points should mostly lie in the +-2 sigma band of the time-aligned prior prediction
    rng = np.random.default_rng(3)
    D, N, K = 6, 20, 21
    mu, Sigma = O.smooth_prior(rng, D, N, n_factors=4)
    noise = np.full(D, 1e-4)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=rng.uniform(2, 4, K + 10),
                              dt=0.02, N=N)
    m = ProMP(D, n_basis=N).fit(demos[:K], 0.02, calibrate=False)
    assert np.min(np.linalg.eigvalsh(m.Sigma_w_)) > 0
    inside, width_ratio = [], []
    for Y in demos[K:]:
        a = 1.0 / ((Y.shape[0] - 1) * 0.02)
        p = m.predict(Y[:0], 0.02, alpha=a, horizon=Y.shape[0])
        z = np.abs(Y - p.mean) / np.sqrt(p.var)
        inside.append(np.mean(z < 2))
        zt = np.linspace(0, 1, Y.shape[0])
        Bt = np.kron(np.eye(D), O.basis(zt, N))
        v_true = (np.diag(Bt @ Sigma @ Bt.T) + np.repeat(noise, Y.shape[0])).reshape(D, -1).T
        width_ratio.append(np.mean(np.sqrt(p.var / v_true)))
    # Gaussian: 95% inside +-2 sigma. 10 held-out movements of strongly correlated points give
    # a coverage estimate with a wide spread, so only gross miscalibration is tested:
    # overconfident (< 80%) or a band so wide that nearly everything is inside at half the width.
    assert 0.80 < np.mean(inside)
    # the band should be about the true width: within a factor 1.5 either way (measured ~1.0)
    assert 1 / 1.5 < np.mean(width_ratio) < 1.5
