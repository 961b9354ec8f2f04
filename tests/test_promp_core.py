"""ProMP core: fast path == literal oracle, online == batch, EM monotone, save / load, bad input."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
import oracle_promp as O  # noqa: E402

from handover_sim.errors import (  # noqa: E402
    FileFormatError, HandoverSimError, InvalidInputError, NotFittedError, ShapeError, UnknownNameError)
from handover_sim.promp import LinearPhase, MultiPhase, ProMP  # noqa: E402

DT = 0.02


def small_data(seed=0, K=5, D=2, N=6, gaps=True):
    rng = np.random.default_rng(seed)
    mu, Sigma = O.smooth_prior(rng, D, N)
    noise = np.linspace(1e-3, 3e-3, D)
    demos, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise,
                              durations=rng.uniform(0.6, 1.0, K), dt=DT, N=N)
    if gaps:
        for i, Y in enumerate(demos):
            a = rng.integers(3, Y.shape[0] // 2)
            Y[a:a + Y.shape[0] // 4, i % D] = np.nan  # a gap in one DoF
            Y[rng.integers(0, Y.shape[0], 3), :] = np.nan  # a few fully missing rows
    return demos, mu, Sigma, noise


def oracle_init(demos, N, ridge, kappa, noise_floor_rel=1e-8):
    """The fast code's EM initialisation, literally: ridge toward 0, then toward the weighted mean."""
    D = demos[0].shape[1]
    Psis = [O.basis(np.linspace(0, 1, Y.shape[0]), N) for Y in demos]
    W0 = np.array([O.lstsq_weights(P, Y, ridge) for P, Y in zip(Psis, demos)])
    obs = np.array([np.concatenate([np.sum(P[~np.isnan(Y[:, d])] ** 2, axis=0) for d in range(D)])
                    for P, Y in zip(Psis, demos)])
    m0 = np.sum(obs * W0, axis=0) / np.sum(obs, axis=0)
    W = np.array([O.lstsq_weights(P, Y, ridge, toward=m0) for P, Y in zip(Psis, demos)])
    K = len(demos)
    mu0 = W.mean(axis=0)
    S = (W - mu0).T @ (W - mu0) / K
    target = np.maximum(np.diag(S).reshape(D, N).mean(axis=1), 1e-12)
    Sigma0 = (K * S + kappa * np.kron(np.diag(target), np.eye(N))) / (K + kappa)
    allv = np.concatenate(demos)
    floor = noise_floor_rel * np.nanvar(allv, axis=0)
    num = np.zeros(D)
    den = np.zeros(D)
    for P, Y, w in zip(Psis, demos, W):
        for d in range(D):
            o = ~np.isnan(Y[:, d])
            if o.sum() > N:  # unbiased: n - N degrees of freedom per demo-DoF
                num[d] += np.sum((Y[o, d] - P[o] @ w[d * N:(d + 1) * N]) ** 2)
                den[d] += o.sum() - N
    return mu0, Sigma0, np.maximum(num / den, floor), target, floor, W


def rel(a, b):
    return np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(1.0, np.max(np.abs(b)))


# ---------------------------------------------------------------------------------------------
def test_em_single_equals_literal_oracle():
    demos, *_ = small_data(0)
    N = 6
    m = ProMP(2, n_basis=N).fit(demos, DT, method="em", max_iter=4, tol=None, calibrate=False)
    mu0, Sigma0, noise0, target, floor, _ = oracle_init(demos, N, m.ridge, m.cov_prior_)
    mu, Sigma, noise, hist = O.em_single(demos, DT, N, mu0=mu0, Sigma0=Sigma0, noise0=noise0,
                                         kappa=m.cov_prior_, target_var=target, noise_floor=floor, n_iter=4)
    # agreement to ~1e-8 relative: both are exact; differences are rounding in different orders
    assert rel(m.mu_w_, mu) < 1e-8
    assert rel(m.Sigma_w_, Sigma) < 1e-8
    assert rel(m.noise_var_, noise) < 1e-8
    assert rel(m.log_likelihood_history_, hist) < 1e-8
    assert m.n_iter_ == 4 and len(m.log_likelihood_history_) == 5


def test_lstsq_equals_literal_ridge_regression():
    demos, *_ = small_data(1)
    N = 6
    m = ProMP(2, n_basis=N).fit(demos, DT, method="lstsq", calibrate=False)
    Psis = [O.basis(np.linspace(0, 1, Y.shape[0]), N) for Y in demos]
    W = np.array([O.lstsq_weights(P, Y, m.ridge) for P, Y in zip(Psis, demos)])
    assert rel(m.mu_w_, W.mean(axis=0)) < 1e-10


def test_predict_equals_literal_oracle_linear_and_fixed_alpha():
    demos, *_ = small_data(2)
    N, D = 6, 2
    m = ProMP(D, n_basis=N).fit(demos, DT, max_iter=20, calibrate=False)
    Y = demos[0][:15].copy()
    Y[4, 1] = np.nan
    T = 60
    for kw in ({"n_samples": 7, "rng": 3}, {"alpha": m.alphas_[1]}):
        p = m.predict(Y, DT, horizon=T, return_cov=True, **kw)
        a = p.phase_samples[:, 0]
        zo = [O.z_linear(aj, Y.shape[0], DT) for aj in a]
        zt = [O.z_linear(aj, T, DT) for aj in a]
        mean, var, cov, w, log_ev = O.predict(m.mu_w_, m.Sigma_w_predict_, m.predict_noise_var_, N, zo, zt, Y, (0, 1))
        assert rel(p.weights, w) < 1e-8
        assert rel(p.mean, mean) < 1e-8
        assert rel(p.var, var) < 1e-8
        assert rel(p.cov, cov) < 1e-8
        assert abs(p.log_evidence - log_ev) < 1e-8 * max(1, abs(log_ev))


def test_predict_partial_dims_equals_oracle():
    demos, *_ = small_data(3, D=3)
    N = 6
    m = ProMP(3, n_basis=N).fit(demos, DT, max_iter=10, calibrate=False)
    Y = demos[1][:20, [2, 0]]
    T = 50
    p = m.predict(Y, DT, dims=[2, 0], n_samples=5, rng=0, horizon=T)
    a = p.phase_samples[:, 0]
    zo = [O.z_linear(aj, Y.shape[0], DT) for aj in a]
    zt = [O.z_linear(aj, T, DT) for aj in a]
    mean, var, _, w, _ = O.predict(m.mu_w_, m.Sigma_w_predict_, m.predict_noise_var_, N, zo, zt, Y, (2, 0))
    assert rel(p.mean, mean) < 1e-8
    assert rel(p.var, var) < 1e-8


def test_online_equals_batch_with_occlusions():
    demos, *_ = small_data(4, D=3)
    m = ProMP(3, n_basis=6).fit(demos, DT, max_iter=15, calibrate=False)
    Y = demos[2][:, [0, 1]].copy()
    Y[5:9, 0] = np.nan
    Y[12, :] = np.nan
    op = m.online(dims=[0, 1], n_samples=20, rng=11)
    for k in range(Y.shape[0]):
        op.update(Y[k])
        if k in (0, 7, 12, Y.shape[0] - 1):
            q = op.predict(horizon=70)
            p = m.predict(Y[:k + 1], DT, dims=[0, 1], n_samples=20, rng=11, horizon=70)
            for f in ("mean", "var", "weights", "z_mean", "alpha_mean"):
                assert np.max(np.abs(getattr(p, f) - getattr(q, f))) < 1e-8, f
            assert abs(p.log_evidence - q.log_evidence) < 1e-8 * max(1, abs(p.log_evidence))
            r = op.predict(horizon=70, out_dims=[2])
            assert np.max(np.abs(r.mean[:, 2] - q.mean[:, 2])) < 1e-8
            assert np.all(np.isnan(r.mean[:, :2]))


def test_em_objective_never_decreases_and_sigma_pd_with_few_demos():
    demos, *_ = small_data(5, K=4, D=3, N=10)
    m = ProMP(3, n_basis=10).fit(demos, DT, max_iter=60, tol=None, calibrate=False)  # K=4 << D N = 30
    h = np.array(m.log_likelihood_history_)
    # EM (MAP-EM) increases the penalised objective; allow only float rounding (1e-10 relative)
    assert np.all(np.diff(h) >= -1e-10 * np.abs(h[1:]))
    assert h[-1] > h[0]
    assert np.min(np.linalg.eigvalsh(m.Sigma_w_)) > 0


def test_determinism_and_no_mutation():
    demos, *_ = small_data(6)
    copies = [Y.copy() for Y in demos]
    m1 = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    m2 = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    for Y, C in zip(demos, copies):
        np.testing.assert_array_equal(Y, C)
    obs = demos[0][:10].copy()
    o2 = obs.copy()
    p1 = m1.predict(obs, DT, rng=5)
    p2 = m2.predict(obs, DT, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(obs, o2)
    np.testing.assert_array_equal(p1.mean, p2.mean)
    np.testing.assert_array_equal(p1.var, p2.var)
    assert np.all(p1.var[~np.isnan(p1.var)] >= 0)


def test_via_points_pin_the_prediction_without_changing_weights():
    demos, *_ = small_data(7, D=3)
    m = ProMP(3, n_basis=6).fit(demos, DT, max_iter=10, calibrate=False)
    obs = demos[0][:10, :1]
    p0 = m.predict(obs, DT, dims=[0], rng=1, horizon=40)
    p = m.predict(obs, DT, dims=[0], rng=1, horizon=40, via=[(0.2, [1, 2], [0.5, -0.3], 1e-8)])
    np.testing.assert_array_equal(p.weights, p0.weights)
    k = 10  # row of t = 0.2 s
    # each sample is pinned to the value within sqrt(var) ~ 1e-4 (var 1e-8), so the mixture too
    assert abs(p.mean[k, 1] - 0.5) < 1e-3 and abs(p.mean[k, 2] + 0.3) < 1e-3
    assert p.var[k, 1] < p0.var[k, 1]


def test_save_load_roundtrip_and_bad_files(tmp_path):
    demos, *_ = small_data(8)
    m = ProMP(2, n_basis=6).fit(demos, DT, calibrate=False)
    f = tmp_path / "m.npz"
    m.save(f)
    m2 = ProMP.load(f)
    p1 = m.predict(demos[0][:10], DT, rng=2)
    p2 = m2.predict(demos[0][:10], DT, rng=2)
    np.testing.assert_array_equal(p1.mean, p2.mean)
    assert m2.log_likelihood_history_ == m.log_likelihood_history_
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip file at all")
    with pytest.raises(FileFormatError):
        ProMP.load(bad)
    foreign = tmp_path / "foreign.npz"
    np.savez(foreign, x=np.zeros(3))
    with pytest.raises(FileFormatError):
        ProMP.load(foreign)
    data = dict(np.load(f))
    data["version"] = np.array(99)
    v = tmp_path / "v99.npz"
    np.savez(v, **data)
    with pytest.raises(FileFormatError):
        ProMP.load(v)
    with pytest.raises(FileFormatError):
        ProMP.load(tmp_path / "missing.npz")


def test_bad_input_raises_named_errors():
    demos, *_ = small_data(9)
    m = ProMP(2, n_basis=6)
    with pytest.raises(NotFittedError):
        m.predict(demos[0][:5], DT)
    cases = [
        (ShapeError, lambda: m.fit([d[:, :1] for d in demos], DT, calibrate=False)),  # wrong D
        (ShapeError, lambda: m.fit([d.ravel() for d in demos], DT, calibrate=False)),  # wrong ndim
        (InvalidInputError, lambda: m.fit(demos[:1], DT, calibrate=False)),  # fewer than 2 demos
        (InvalidInputError, lambda: m.fit([np.full((10, 2), np.nan)] + demos, DT, calibrate=False)),  # all NaN
        (InvalidInputError, lambda: m.fit([np.zeros((0, 2))] + demos, DT, calibrate=False)),  # empty
        (InvalidInputError, lambda: m.fit([np.full((10, 2), np.inf)] + demos, DT, calibrate=False)),  # inf
        (InvalidInputError, lambda: m.fit(demos, 0.0, calibrate=False)),  # dt <= 0
        (InvalidInputError, lambda: m.fit(demos, -1.0, calibrate=False)),
        (UnknownNameError, lambda: m.fit(demos, DT, method="magic", calibrate=False)),
        (InvalidInputError, lambda: ProMP(0)),
        (InvalidInputError, lambda: ProMP(2, n_basis=1)),
        (ShapeError, lambda: ProMP(2, noise_var=[1.0, 1.0, 1.0])),
    ]
    for err, f in cases:
        with pytest.raises(err):
            f()
    m.fit(demos, DT, calibrate=False)
    T_max = int(round(m.max_duration_ / DT)) + 1
    cases = [
        (InvalidInputError, lambda: m.predict(demos[0][:5], 0.0)),
        (ShapeError, lambda: m.predict(demos[0][:5, :1], DT)),  # wrong width for dims
        (InvalidInputError, lambda: m.predict(demos[0][:5, :1], DT, dims=[2])),  # out of range
        (InvalidInputError, lambda: m.predict(demos[0][:5, :1], DT, dims=[-1])),
        (InvalidInputError, lambda: m.predict(np.full((5, 2), np.inf), DT)),
        (InvalidInputError, lambda: m.predict(np.zeros((T_max + 1, 2)), DT)),  # too long
        (InvalidInputError, lambda: m.predict(demos[0][:5], DT, n_samples=0)),
        (ShapeError, lambda: m.predict(demos[0][:5], DT, alpha=[1.0, 2.0])),
        (InvalidInputError, lambda: m.predict(demos[0][:5], DT, horizon=0)),
        (InvalidInputError, lambda: m.predict(demos[0][:5], DT, via=[(0.1, [0], [1.0])])),
        (InvalidInputError, lambda: m.online(dims=[5])),
    ]
    for err, f in cases:
        with pytest.raises(err):
            f()
    op = m.online(dims=[0], rng=0)
    with pytest.raises(ShapeError):
        op.update([1.0, 2.0])
    with pytest.raises(InvalidInputError):
        op.update([np.inf])
    for _ in range(op.n_max):
        op.update([0.0])
    with pytest.raises(InvalidInputError):  # longer than any duration the model allows
        op.update([0.0])
    assert issubclass(InvalidInputError, HandoverSimError)


def test_multiphase_fit_and_predict_equal_literal_oracle():
    demos, *_ = small_data(10, K=4, gaps=False)
    N, P, t_max = 6, 2, 1.2
    ph = MultiPhase(P, t_max)
    m = ProMP(2, n_basis=N, phase=ph, n_phase_samples=5,
              phase_proposal="prior").fit(demos, DT, max_iter=1, tol=None, rng=4, calibrate=False)
    # replicate the fast code's initial phase prior and first draw
    mu0, Sigma0, noise0, target, floor, _ = oracle_init(demos, N, m.ridge, m.cov_prior_)
    A = np.array([np.full(P, 1.0 / ((Y.shape[0] - 1) * DT)) for Y in demos])
    mu_a = A.mean(axis=0)
    a_floor = (1e-3 * np.mean(np.abs(mu_a))) ** 2
    Sa0 = np.cov(A.T, ddof=1) + a_floor * np.eye(P) + (m.alpha_init_spread * np.mean(mu_a)) ** 2 * np.eye(P)
    rng = np.random.default_rng(4)
    alphas = mu_a + rng.standard_normal((5, P)) @ np.linalg.cholesky(Sa0).T
    mu, Sigma, noise, mu_a1, Sa1, Ea, obj = O.em_multi_step(
        demos, DT, N, t_max, alphas, mu0, Sigma0, noise0, kappa=m.cov_prior_, target_var=target,
        noise_floor=floor)
    assert rel(m.mu_w_, mu) < 1e-8
    assert rel(m.Sigma_w_, Sigma) < 1e-8
    assert rel(m.noise_var_, noise) < 1e-8
    assert rel(m.mu_alpha_, mu_a1) < 1e-8
    assert rel(m.Sigma_alpha_, Sa1 + a_floor * np.eye(P)) < 1e-8
    assert rel(m.alphas_, Ea) < 1e-8
    assert abs(m.data_log_likelihood_history_[0] - obj) < 1e-8 * abs(obj)
    # prediction with MultiPhase samples
    Y = demos[0][:12]
    T = 55
    p = m.predict(Y, DT, n_samples=4, rng=1, horizon=T)
    zo = [O.z_multi(a, Y.shape[0], DT, t_max) for a in p.phase_samples]
    zt = [O.z_multi(a, T, DT, t_max) for a in p.phase_samples]
    mean, var, _, w, _ = O.predict(m.mu_w_, m.Sigma_w_predict_, m.predict_noise_var_, N, zo, zt, Y, (0, 1))
    assert rel(p.weights, w) < 1e-8
    assert rel(p.mean, mean) < 1e-8
    assert rel(p.var, var) < 1e-8


def test_mean_only_prediction_and_held_tail():
    demos, *_ = small_data(11)
    m = ProMP(2, n_basis=6).fit(demos, DT, max_iter=10, calibrate=False)
    obs = demos[0][:10]
    full = m.predict(obs, DT, rng=3, horizon=200)  # far past every sample's duration: z held at 1
    fast = m.predict(obs, DT, rng=3, horizon=200, return_var=False)
    # bit-equal by construction: return_var only skips the variance; the mean comes from the same code
    np.testing.assert_array_equal(full.mean, fast.mean)
    assert np.all(np.isnan(fast.var))
    np.testing.assert_allclose(full.mean[-1], full.mean[-50])  # held final value
    a = full.phase_samples[:, 0]
    zo = [O.z_linear(x, 10, DT) for x in a]
    zt = [O.z_linear(x, 200, DT) for x in a]
    mean, var, _, _, _ = O.predict(m.mu_w_, m.Sigma_w_predict_, m.predict_noise_var_, 6, zo, zt, obs, (0, 1))
    assert rel(full.mean, mean) < 1e-8 and rel(full.var, var) < 1e-8


def test_multiphase_z_matches_literal_euler_and_durations():
    ph = MultiPhase(3, 2.0, width=0.5)
    a = np.array([[0.4, 0.9, 0.6], [1.0, 0.2, 0.5]])
    z = ph.z(a, 150, 0.02)
    for j in range(2):
        np.testing.assert_allclose(z[j], O.z_multi(a[j], 150, 0.02, 2.0), atol=1e-12)
    d = ph.durations(a, 0.02)
    for j in range(2):
        k = int(np.argmax(z[j] >= 1.0))
        assert (k - 1) * 0.02 <= d[j] <= k * 0.02 + 1e-12  # reaches 1 between rows k-1 and k
    lp = LinearPhase()
    np.testing.assert_allclose(lp.z([[0.5]], 5, 0.5)[0], [0, 0.25, 0.5, 0.75, 1.0])
    assert lp.durations([[0.25]], 0.01)[0] == 4.0


def test_multiphase_em_runs_with_default_proposal():
    demos, *_ = small_data(12, K=5, gaps=True)
    m = ProMP(2, n_basis=6, phase=MultiPhase(2, 1.2), n_phase_samples=8).fit(demos, DT, max_iter=5, rng=0, calibrate=False)
    assert m.alphas_.shape == (5, 2) and m.n_iter_ <= 5
    assert np.min(np.linalg.eigvalsh(m.Sigma_alpha_)) > 0
    assert np.min(np.linalg.eigvalsh(m.Sigma_w_)) > 0
    assert np.all(np.isfinite(m.log_likelihood_history_))
    m2 = ProMP(2, n_basis=6, phase=MultiPhase(2, 1.2), n_phase_samples=8).fit(demos, DT, max_iter=5, rng=0, calibrate=False)
    np.testing.assert_array_equal(m.mu_w_, m2.mu_w_)  # same seed, same result, bit for bit
    p = m.predict(demos[0][:10], DT, rng=0)
    assert p.mean.shape[0] <= int(round(1.2 / DT)) + 1  # default horizon within t_max
    with pytest.raises(InvalidInputError):  # a demo longer than t_max
        ProMP(2, n_basis=6, phase=MultiPhase(2, 0.5)).fit(demos, DT, calibrate=False)


def literal_predict_with_via(m, Y, dims, alphas, T, via):
    """eq. (19)-(26) for given linear-phase samples, with via points as extra Gaussian observations
    (eq. 3 rows with their own variance) applied to each sample's full weight posterior AFTER the
    phase weighting, literally: explicit D N x D N posteriors and an explicit Kalman update."""
    D, N = m.n_dofs, m.n_basis
    n = Y.shape[0]
    Yfull = np.full((n, D), np.nan)
    Yfull[:, list(dims)] = Y
    mask = ~np.isnan(Yfull)
    Dvec = O.observed_vector(Yfull)
    lls, mus, covs = [], [], []
    for a in alphas:
        Psi_ij, dof = O.psi_matrix(O.basis(O.z_linear(a, n, DT), N), mask)
        lls.append(O.loglik(Psi_ij, Dvec, dof, m.mu_w_, m.Sigma_w_predict_, m.predict_noise_var_))  # eq. (20)-(22)
        mw, Sw = O.posterior(Psi_ij, Dvec, dof, m.mu_w_, m.Sigma_w_, m.noise_var_)  # eq. (12)-(13)
        B = O.basis(O.z_linear(a, T, DT), N)
        rows = [(int(round(t / DT)), d, v, s) for t, ds, vs, s in via for d, v in zip(ds, vs)]
        Hv = np.zeros((len(rows), D * N))
        for e, (k, d, _, _) in enumerate(rows):
            Hv[e, d * N:(d + 1) * N] = B[k]
        yv = np.array([v for _, _, v, _ in rows])
        Sv = Hv @ Sw @ Hv.T + np.diag([s for _, _, _, s in rows])
        K = Sw @ Hv.T @ np.linalg.inv(Sv)
        mw = mw + K @ (yv - Hv @ mw)
        Sw = Sw - K @ Hv @ Sw
        Psi_j, dof_out = O.psi_matrix(B, np.ones((T, D), bool))
        mus.append(Psi_j @ mw)  # eq. (25)
        covs.append(np.diag(m.predict_noise_var_[dof_out]) + Psi_j @ Sw @ Psi_j.T)  # eq. (26)
    lls = np.array(lls)
    w = np.exp(lls - lls.max())
    w /= w.sum()  # eq. (19)
    mu = sum(wj * mj for wj, mj in zip(w, mus))  # eq. (23)
    var = sum(wj * (np.diag(Cj) + mj * mj) for wj, mj, Cj in zip(w, mus, covs)) - mu * mu  # eq. (24)
    return mu.reshape(D, T).T, var.reshape(D, T).T, w


def test_fast_via_prediction_equals_literal_reference_batch_and_online():
    demos, *_ = small_data(13, D=4, N=6)
    m = ProMP(4, n_basis=6).fit(demos, DT, max_iter=10, calibrate=False)
    dims, robot = [0, 1], [2, 3]
    Y = demos[3][:, dims].copy()
    Y[6:9, 1] = np.nan  # occluded rows: single-scalar updates
    Y[11, :] = np.nan
    T = 60
    op = m.online(dims=dims, n_samples=9, rng=5)
    for k in range(26):
        op.update(Y[k])
        if k not in (0, 8, 17, 25):
            continue
        q = np.array([0.4, -0.1]) + 0.01 * k  # via values (any finite values are legal)
        cases = [
            # the policy's call: via on the output DoFs at the current row (one shared basis row)
            ([(k * DT, robot, q, 1e-6)], robot),
            # entries at different rows, on an observed DoF and on a DoF not in out_dims
            ([(k * DT, [2], q[:1], 1e-4), ((k + 20) * DT, [0, 3], [0.3, -0.2], 1e-3)], [3, 1]),
        ]
        for via, out in cases:
            p_on = op.predict(horizon=T, via=via, out_dims=out)
            p_b = m.predict(Y[:k + 1], DT, dims=dims, n_samples=9, rng=5, horizon=T, via=via, out_dims=out)
            mean, var, w = literal_predict_with_via(m, Y[:k + 1], dims, p_on.phase_samples[:, 0], T, via)
            for p in (p_on, p_b):
                assert rel(p.weights, w) < 1e-8
                assert rel(p.mean[:, out], mean[:, out]) < 1e-8
                assert rel(p.var[:, out], var[:, out]) < 1e-8
                others = [d for d in range(4) if d not in out]
                assert np.all(np.isnan(p.mean[:, others])) and np.all(np.isnan(p.var[:, others]))
            # mean-only path: the same mean, bit for bit (the same code computes it; only the
            # variance is skipped), and NaN variance
            p_m = op.predict(horizon=T, via=via, out_dims=out, return_var=False)
            np.testing.assert_array_equal(p_m.mean, p_on.mean)
            assert np.all(np.isnan(p_m.var))
            # steps=: the same values at the requested rows, NaN elsewhere, same shapes
            st = [k, k + 1, T - 1]
            p_s = op.predict(horizon=T, via=via, out_dims=out, steps=st)
            assert p_s.mean.shape == p_on.mean.shape
            np.testing.assert_allclose(p_s.mean[st][:, out], p_on.mean[st][:, out], rtol=0, atol=1e-10)
            np.testing.assert_allclose(p_s.var[st][:, out], p_on.var[st][:, out], rtol=0, atol=1e-10)
            np.testing.assert_array_equal(p_s.z_mean, p_on.z_mean)
            assert np.all(np.isnan(np.delete(p_s.mean, st, axis=0)))
            if k == 17:  # batch, with the per-row covariance, at the same rows
                kw = dict(dims=dims, n_samples=9, rng=5, horizon=T, via=via, out_dims=out, return_cov=True)
                c_all = m.predict(Y[:k + 1], DT, **kw)
                c_st = m.predict(Y[:k + 1], DT, steps=st, **kw)
                assert rel(c_all.mean[:, out], mean[:, out]) < 1e-8
                # steps= selects rows of the same computation, so these are equal bit for bit
                np.testing.assert_array_equal(c_st.cov[st], c_all.cov[st])
                np.testing.assert_array_equal(c_st.mean[st], c_all.mean[st])
                assert np.all(np.isnan(np.delete(c_st.cov, st, axis=0)))
    with pytest.raises(InvalidInputError):
        op.predict(horizon=T, steps=[T])
    with pytest.raises(InvalidInputError):
        op.predict(horizon=T, steps=[0.5])


def test_proposal_equal_to_prior_changes_nothing_and_online_takes_observed_rows():
    demos, *_ = small_data(seed=3, gaps=False)
    m = ProMP(2, n_basis=6).fit(demos, DT, method="lstsq", calibrate=False)
    Y = demos[0][:12]
    p0 = m.predict(Y, DT, n_samples=9, rng=5)
    # q = p: the samples are the prior's and their importance weights are exactly 1
    p1 = m.predict(Y, DT, n_samples=9, rng=5, proposal=(m.mu_alpha_, m.Sigma_alpha_))
    assert np.array_equal(p0.phase_samples, p1.phase_samples)
    assert rel(p1.mean, p0.mean) < 1e-12 and rel(p1.var, p0.var) < 1e-12
    assert abs(p1.log_evidence - p0.log_evidence) < 1e-9
    # online(observed=rows) then update == batch on all rows
    op = m.online(n_samples=9, rng=5, observed=Y[:7])
    for y in Y[7:]:
        op.update(y)
    p2 = op.predict()
    assert rel(p2.mean, p0.mean) < 1e-8 and rel(p2.var, p0.var) < 1e-8
    assert np.allclose(op.weights, p0.weights, atol=1e-10)


def test_importance_weights_give_the_prior_times_likelihood_posterior():
    """With samples from a shifted, narrower proposal, the weighted phase mean must equal the
    posterior mean E[alpha | D] of prior x likelihood, computed here by quadrature on a grid."""
    demos, *_ = small_data(seed=4, K=8, gaps=False)
    m = ProMP(2, n_basis=6).fit(demos, DT, method="lstsq", calibrate=False)
    Y = demos[1][:6]  # a short window: a broad likelihood, so the prior matters
    mu, sd = float(m.mu_alpha_[0]), float(np.sqrt(m.Sigma_alpha_[0, 0]))
    grid = np.linspace(max(mu - 5 * sd, 1e-3), mu + 5 * sd, 801)
    ll = np.array([m.predict(Y, DT, alpha=a, return_var=False).log_evidence for a in grid])
    lp = ll - 0.5 * ((grid - mu) / sd) ** 2
    w = np.exp(lp - lp.max())
    post_mean = float(w @ grid / w.sum())
    post_sd = float(np.sqrt(w @ (grid - post_mean) ** 2 / w.sum()))
    S = 4000
    prop = (np.array([post_mean + 0.5 * post_sd]), np.array([[(1.5 * post_sd) ** 2]]))
    p = m.predict(Y, DT, n_samples=S, rng=0, proposal=prop, return_var=False)
    ess = 1.0 / np.sum(p.weights ** 2)
    # self-normalised IS: standard error of the mean is about post_sd / sqrt(ESS); 5 of them
    assert abs(p.alpha_mean[0] - post_mean) < 5 * post_sd / np.sqrt(ess), (p.alpha_mean, post_mean, ess)


def test_refine_finds_a_phase_the_prior_samples_miss():
    """A movement 3 prior std faster than the mean: 15 prior samples miss the posterior; 4 rounds
    of importance resampling must find the posterior mean E[alpha | D] of prior x likelihood
    (quadrature on a grid) to within 3 standard errors (post_sd / sqrt(ESS))."""
    demos, mu, Sigma, noise = small_data(seed=5, K=10, gaps=False)
    m = ProMP(2, n_basis=6).fit(demos, DT, method="lstsq", calibrate=False)
    mu_a, sd_a = float(m.mu_alpha_[0]), float(np.sqrt(m.Sigma_alpha_[0, 0]))
    a_true = mu_a + 3.0 * sd_a
    rng = np.random.default_rng(1)
    Ys, _ = O.sample_demos(rng, mu=mu, Sigma=Sigma, noise=noise, durations=[1.0 / a_true], dt=DT, N=6)
    Y = Ys[0][: int(0.8 * Ys[0].shape[0])]
    grid = np.linspace(mu_a - 2 * sd_a, mu_a + 6 * sd_a, 400)
    ll = np.array([m.predict(Y, DT, alpha=a, return_var=False).log_evidence for a in grid])
    lp = ll - 0.5 * ((grid - mu_a) / sd_a) ** 2
    w = np.exp(lp - lp.max())
    post_mean = float(w @ grid / w.sum())
    post_sd = float(np.sqrt(w @ (grid - post_mean) ** 2 / w.sum()))
    p0 = m.predict(Y, DT, n_samples=15, rng=2)
    p4 = m.predict(Y, DT, n_samples=15, rng=2, refine=4)
    ess4 = 1.0 / np.sum(p4.weights ** 2)
    err0 = abs(p0.alpha_mean[0] - post_mean)
    err4 = abs(p4.alpha_mean[0] - post_mean)
    assert err0 > post_sd  # the premise: the prior's samples are far from the posterior
    assert err4 < 3 * post_sd / np.sqrt(ess4), (err0, err4, post_sd, ess4)
    with pytest.raises(InvalidInputError):
        m.predict(Y, DT, refine=-1)
    with pytest.raises(ShapeError):
        m.predict(Y, DT, proposal=(np.zeros(2), np.eye(2)))
    with pytest.raises(InvalidInputError):
        m.predict(Y, DT, proposal=(np.array([0.5]), np.array([[-1.0]])))
    with pytest.raises(InvalidInputError):
        m.predict(Y, DT, alpha=1.0, proposal=(m.mu_alpha_, m.Sigma_alpha_))
    with pytest.raises(InvalidInputError):
        m.proposal_from(p0, inflate=0.0)


def test_phase_grid_rows_evaluated_on_demand_equal_one_pass():
    """The basis rows of the phase grid are evaluated in pieces as they are read; every row equals
    the one-pass evaluation exactly (and the basis its closed form), whatever the reading order."""
    from handover_sim.promp import GaussianBasis
    from handover_sim.promp.posterior import PhaseGrid

    basis = GaussianBasis(20)
    phase = LinearPhase()
    alphas = np.array([[0.1], [0.25], [0.31], [0.5], [1.7]])  # 1/s: the slowest never reaches z = 1
    n_max = 900
    ref = PhaseGrid(phase, basis, alphas, 0.01, n_max).Psi  # all rows at once
    Z = phase.z(alphas, n_max, 0.01)
    assert ref.shape == (5, 900, 20)
    c = np.linspace(0.0, 1.0, 20)
    b = np.exp(-0.5 * ((Z[:, :, None] - c) * 19.0) ** 2)
    np.testing.assert_allclose(ref, b / b.sum(axis=-1, keepdims=True), rtol=1e-12, atol=0)
    g = PhaseGrid(phase, basis, alphas, 0.01, n_max)
    for r in (1, 3, 70, 71, 64 * 3 + 5, 400):
        P = g.psi(r)
        assert np.array_equal(P[:, :r], ref[:, :r])
    assert np.array_equal(g.psi_rows(np.arange(5)[:, None], np.array([[5, 899, 10**6]])), ref[:, [5, 899, 899]])
    assert np.array_equal(g.Psi, ref)
    Zr, Pr = g.rows(slice(None), n_max + 3)  # rows past the grid repeat the last one
    assert np.array_equal(Pr[:, n_max:], np.repeat(ref[:, -1:], 3, axis=1))
