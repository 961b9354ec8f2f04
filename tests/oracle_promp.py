"""A slow, literal transcription of the paper's equations (Ewerton et al., IROS 2015, Sec. III).

It is the correctness oracle of the fast code in handover_sim.promp (tests) and the "literal" side
of scripts/bench_promp.py. It builds every matrix of the paper explicitly: Psi_i over the observed
entries (eq. 3-4, block-diagonal over DoFs), Sigma_D = R + Psi Sigma_w Psi^T (eq. 22), the
posterior by explicit inverses (eq. 7-8 / 12-13), the full trajectory covariance Sigma_tau (eq. 26).
The only additions to the paper, mirrored from the fast code, are a per-DoF noise R = diag(sigma_d^2)
instead of sigma^2 I, the MAP prior on Sigma_w (Sigma = (K S + kappa T) / (K + kappa)) and the noise
M-step. Note: eq. (21)-(22) print the posterior mu_wij, Sigma_wij; the evidence p(D | alpha_j) of
eq. (20) is the prior predictive, so mu_w, Sigma_w are used here (as in the fast code).
"""

from __future__ import annotations

import numpy as np
from scipy.stats import multivariate_normal


def basis(z, N, width=None):
    """Normalized Gaussian basis, shape (len(z), N), literally exp(.) / sum exp(.)."""
    c = np.linspace(0, 1, N)
    h = 1.0 / (N - 1) if width is None else width
    z = np.asarray(z, dtype=float)
    out = np.zeros((z.shape[0], N))
    for k in range(z.shape[0]):
        b = np.array([np.exp(-((z[k] - c[n]) ** 2) / (2 * h * h)) for n in range(N)])
        out[k] = b / b.sum()
    return out


def z_linear(alpha, n_steps, dt):
    """z(t) = alpha t held at 1 (eq. 1)."""
    return np.array([min(alpha * k * dt, 1.0) for k in range(n_steps)])


def z_multi(alpha, n_steps, dt, t_max):
    """Euler integration of zdot = phi(t)^T alpha (eq. 11), held at Z = 1 once reached."""
    P = len(alpha)
    z = np.zeros(n_steps)
    reached = False
    for k in range(1, n_steps):
        phi = basis(np.array([(k - 1) * dt / t_max]), P)[0]
        z[k] = z[k - 1] + dt * float(phi @ alpha)
        if reached or z[k] >= 1.0:
            reached = True
            z[k] = 1.0
    return np.clip(z, 0.0, 1.0)


def psi_matrix(Psi_rows, mask):
    """Psi_i of eq. (4) extended block-diagonally over DoFs, rows = observed entries (DoF-major).

    Psi_rows (T, N), mask (T, D) -> (n_obs, D N) and the (n_obs,) DoF index of each row.
    """
    T, N = Psi_rows.shape
    D = mask.shape[1]
    rows, dof = [], []
    for d in range(D):
        for k in range(T):
            if mask[k, d]:
                r = np.zeros(D * N)
                r[d * N:(d + 1) * N] = Psi_rows[k]
                rows.append(r)
                dof.append(d)
    return np.array(rows).reshape(-1, D * N), np.array(dof, dtype=int)


def observed_vector(Y):
    """D_i of eq. (3): the observed entries, DoF-major (same order as psi_matrix)."""
    return np.concatenate([Y[~np.isnan(Y[:, d]), d] for d in range(Y.shape[1])])


def lstsq_weights(Psi_rows, Y, ridge, toward=None):
    """Ridge regression per DoF: (Psi^T Psi + lam I) w = Psi^T y + lam m, lam = ridge tr(Psi^T Psi) / N."""
    T, N = Psi_rows.shape
    D = Y.shape[1]
    w = np.zeros(D * N)
    for d in range(D):
        o = ~np.isnan(Y[:, d])
        P = Psi_rows[o]
        G = P.T @ P
        lam = ridge * max(np.trace(G) / N, 1e-12)
        m = np.zeros(N) if toward is None else toward[d * N:(d + 1) * N]
        w[d * N:(d + 1) * N] = np.linalg.solve(G + lam * np.eye(N), P.T @ Y[o, d] + lam * m)
    return w


def loglik(Psi, Dvec, dof, mu, Sigma, noise):
    """log N(D; Psi mu, R + Psi Sigma Psi^T) (eq. 2 / 20-22)."""
    if Dvec.size == 0:
        return 0.0
    R = np.diag(noise[dof])
    return float(multivariate_normal.logpdf(Dvec, mean=Psi @ mu, cov=R + Psi @ Sigma @ Psi.T))


def posterior(Psi, Dvec, dof, mu, Sigma, noise):
    """eq. (7)-(8): Sigma_wi = (Psi^T R^-1 Psi + Sigma^-1)^-1, mu_wi = Sigma_wi (Psi^T R^-1 D + Sigma^-1 mu)."""
    Rinv = np.diag(1.0 / noise[dof]) if Dvec.size else np.zeros((0, 0))
    Sinv = np.linalg.inv(Sigma)
    Sw = np.linalg.inv(Psi.T @ Rinv @ Psi + Sinv)
    mw = Sw @ (Psi.T @ Rinv @ Dvec + Sinv @ mu)
    return mw, Sw


def m_step(items, resp, K, D, N, kappa, target_var, noise_fixed, noise_floor):
    """eq. (9)-(10) / (14)-(15) with weights resp, MAP prior on Sigma_w, and the noise M-step.

    items: list of (Psi, Dvec, dof, mu_wij, Sigma_wij).
    """
    W = np.sum(resp)
    mu = sum(r * it[3] for r, it in zip(resp, items)) / W
    S = sum(r * (np.outer(it[3] - mu, it[3] - mu) + it[4]) for r, it in zip(resp, items)) / W
    T = np.kron(np.diag(target_var), np.eye(N))
    Sigma = (K * S + kappa * T) / (K + kappa)
    if noise_fixed is not None:
        return mu, Sigma, np.array(noise_fixed, dtype=float)
    num = np.zeros(D)
    den = np.zeros(D)
    for r, (Psi, Dvec, dof, mw, Sw) in zip(resp, items):
        res = Dvec - Psi @ mw
        for e in range(Dvec.size):
            d = dof[e]
            num[d] += r * (res[e] ** 2 + Psi[e] @ Sw @ Psi[e])
            den[d] += r
    return mu, Sigma, np.maximum(num / den, noise_floor)


def em_single(demos, dt, N, *, mu0, Sigma0, noise0, kappa, target_var, noise_floor, n_iter,
              noise_fixed=None):
    """n_iter iterations of eq. (7)-(10) with z_i(t) = t / T_i; returns mu, Sigma, noise, objective list."""
    D = demos[0].shape[1]
    K = len(demos)
    data = []
    for Y in demos:
        z = z_linear(1.0 / ((Y.shape[0] - 1) * dt), Y.shape[0], dt)
        Psi, dof = psi_matrix(basis(z, N), ~np.isnan(Y))
        data.append((Psi, observed_vector(Y), dof))
    mu, Sigma, noise = mu0, Sigma0, noise0
    hist = []
    for it in range(n_iter + 1):
        ll = sum(loglik(P, Dv, dof, mu, Sigma, noise) for P, Dv, dof in data)
        Sinv = np.linalg.inv(Sigma)
        lp = -0.5 * kappa * (np.linalg.slogdet(Sigma)[1] + np.trace(np.kron(np.diag(target_var), np.eye(N)) @ Sinv))
        hist.append(ll + lp)
        if it == n_iter:
            break
        items = [(P, Dv, dof, *posterior(P, Dv, dof, mu, Sigma, noise)) for P, Dv, dof in data]
        mu, Sigma, noise = m_step(items, np.ones(K), K, D, N, kappa, target_var, noise_fixed, noise_floor)
    return mu, Sigma, noise, hist


def predict(mu, Sigma, noise, N, z_obs_list, z_out_list, observed, dims):
    """eq. (19)-(26) for given phase samples.

    z_obs_list[j] : (m,) phase of the observed rows under alpha_j; z_out_list[j] : (T,) on the output grid.
    observed : (m, len(dims)). Returns mean (T, D), var (T, D), cov (T, D, D), weights (S,), log_ev.
    """
    D = noise.shape[0]
    S = len(z_obs_list)
    Yfull = np.full((observed.shape[0], D), np.nan)
    Yfull[:, list(dims)] = observed
    mask = ~np.isnan(Yfull)
    Dvec = observed_vector(Yfull)
    lls, mus_tau, covs_tau = [], [], []
    for j in range(S):
        Psi_ij, dof = psi_matrix(basis(z_obs_list[j], N), mask)
        lls.append(loglik(Psi_ij, Dvec, dof, mu, Sigma, noise))  # eq. (20)-(22)
        mw, Sw = posterior(Psi_ij, Dvec, dof, mu, Sigma, noise)  # eq. (12)-(13)
        T = len(z_out_list[j])
        Psi_j, dof_out = psi_matrix(basis(z_out_list[j], N), np.ones((T, D), bool))
        mus_tau.append(Psi_j @ mw)  # eq. (25)
        covs_tau.append(np.diag(noise[dof_out]) + Psi_j @ Sw @ Psi_j.T)  # eq. (26)
    lls = np.array(lls)
    w = np.exp(lls - lls.max())
    w /= w.sum()  # eq. (19)
    mu_tau = sum(wj * m for wj, m in zip(w, mus_tau))  # eq. (23)
    Sig_tau = sum(wj * (C + np.outer(m, m)) for wj, m, C in zip(w, mus_tau, covs_tau)) - np.outer(mu_tau, mu_tau)  # eq. (24)
    T = len(z_out_list[0])
    mean = mu_tau.reshape(D, T).T  # DoF-major
    var = np.diag(Sig_tau).reshape(D, T).T
    cov = np.zeros((T, D, D))
    for t in range(T):
        idx = [d * T + t for d in range(D)]
        cov[t] = Sig_tau[np.ix_(idx, idx)]
    log_ev = float(np.log(np.mean(np.exp(lls - lls.max()))) + lls.max())
    return mean, var, cov, w, log_ev


def em_multi_step(demos, dt, N, t_max, alphas, mu, Sigma, noise, *, kappa, target_var, noise_floor,
                  noise_fixed=None):
    """One iteration of eq. (12)-(18) with the given samples alpha_j (S, P)."""
    D = demos[0].shape[1]
    K = len(demos)
    S = alphas.shape[0]
    data = []
    for Y in demos:
        row = []
        for j in range(S):
            z = z_multi(alphas[j], Y.shape[0], dt, t_max)
            Psi, dof = psi_matrix(basis(z, N), ~np.isnan(Y))
            row.append((Psi, observed_vector(Y), dof))
        data.append(row)
    ll = np.array([[loglik(*data[i][j], mu, Sigma, noise) for j in range(S)] for i in range(K)])
    resp = np.exp(ll - ll.max(axis=1, keepdims=True))
    resp /= resp.sum(axis=1, keepdims=True)  # p(alpha_j | D_i)
    items = [(*data[i][j], *posterior(*data[i][j], mu, Sigma, noise)) for i in range(K) for j in range(S)]
    mu, Sigma, noise = m_step(items, resp.ravel(), K, D, N, kappa, target_var, noise_fixed, noise_floor)  # (14)-(15)
    ll2 = np.array([[loglik(*data[i][j], mu, Sigma, noise) for j in range(S)] for i in range(K)])
    r2 = np.exp(ll2 - ll2.max(axis=1, keepdims=True))
    r2 /= r2.sum(axis=1, keepdims=True)
    Ea = r2 @ alphas  # eq. (16)
    mu_a = Ea.mean(axis=0)  # eq. (17)
    Sigma_a = sum(r2[i, j] * np.outer(alphas[j] - mu_a, alphas[j] - mu_a) for i in range(K) for j in range(S)) / r2.sum()  # eq. (18)
    objective = float(np.sum(np.log(np.mean(np.exp(ll - ll.max(axis=1, keepdims=True)), axis=1)) + ll.max(axis=1)))
    return mu, Sigma, noise, mu_a, Sigma_a, Ea, objective


def sample_demos(rng, *, mu, Sigma, noise, durations, dt, N, z_fn=None):
    """Demos drawn from a known ProMP by eq. (3): w ~ N(mu, Sigma), y = Psi(z(t)) w + eps.

    durations : (K,) seconds; z_fn(k, n_steps) -> (n_steps,) phase (default linear t / T_k).
    Returns (demos list of (T_k, D), weights (K, D N)).
    """
    D = noise.shape[0]
    L = np.linalg.cholesky(Sigma)
    demos, W = [], []
    for k, T in enumerate(durations):
        n = int(round(T / dt)) + 1
        z = np.linspace(0, 1, n) if z_fn is None else z_fn(k, n)
        w = mu + L @ rng.standard_normal(mu.shape[0])
        Psi = basis(z, N)
        Y = Psi @ w.reshape(D, N).T + rng.standard_normal((n, D)) * np.sqrt(noise)
        demos.append(Y)
        W.append(w)
    return demos, np.array(W)


def smooth_prior(rng, D, N, *, n_factors=3, scale=1.0, jitter=1e-4):
    """A known weight distribution: smooth random mean, low-rank-plus-diagonal covariance."""
    t = np.linspace(0, 1, N)
    mu = np.concatenate([np.sin(2 * np.pi * (t + rng.uniform())) * scale + rng.normal() for _ in range(D)])
    F = np.zeros((D * N, n_factors))
    for f in range(n_factors):
        for d in range(D):
            F[d * N:(d + 1) * N, f] = 0.3 * scale * np.cos(np.pi * (f + 1) * t + rng.uniform(0, np.pi)) * rng.normal()
    Sigma = F @ F.T + jitter * scale ** 2 * np.eye(D * N)
    return mu, Sigma
