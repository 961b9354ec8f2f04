"""The EM with phase parameters per demo (eq. 12-18, the multi-parameter phase of eq. 11).

- `em_multi`: alternate the EM for {mu_w, Sigma_w} (`learn`'s E- and M-steps on each demo's
  statistics under sampled phases) with the one for {mu_alpha, Sigma_alpha}, the phase samples
  weighted by p(alpha_j | D_i).
- `end_constraints`: the hyperplane c_i^T alpha = 1 on which a whole demo's alpha lies.
- `register_phases`: the EM's starting phases, by registration of each demo to the mean shape.
"""

from __future__ import annotations

import numpy as np

from handover_sim.promp.gaussian import as_rng, chol, logdet_from_chol, logsumexp, symmetrize
from handover_sim.promp.learn import (
    LOG2PI, EMResult, demo_stats, e_step, has_converged, init_from_lstsq, log_prior_sigma, m_step)

__all__ = ["em_multi", "end_constraints", "register_phases"]


def _log_mvn(X: np.ndarray, mean: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(x; mean, cov) for rows of X (..., P)."""
    L = chol(cov, what="phase covariance")
    d = np.linalg.solve(L, (X - mean).reshape(-1, mean.shape[0]).T).T
    P = mean.shape[0]
    out = -0.5 * (np.sum(d * d, axis=1) + P * LOG2PI + float(logdet_from_chol(L)))
    return out.reshape(X.shape[:-1])


def _constrained_draws(mu_a, Sigma_a, La, eps, C_end):
    """Draws from N(alpha; mu_a, Sigma_a) conditioned on c_i^T alpha = 1 for every demo i.

    x_j = mu_a + L eps_j ~ N(mu_a, Sigma_a); alpha_ij = x_j - g_i (c_i^T x_j - 1) with the gain
    g_i = Sigma_a c_i / (c_i^T Sigma_a c_i) is an exact draw from the conditional Gaussian (the
    common eps_j keep the Monte Carlo objective smooth in the parameters).

    Returns
    -------
    alphas : (K, S, P)
    log_end : float, sum_i log N(1; c_i^T mu_a, c_i^T Sigma_a c_i), the density of the demos'
        end conditions (their durations), part of the marginal likelihood
    """
    x = mu_a + eps @ La.T  # (S, P)
    Sc = C_end @ Sigma_a  # (K, P), rows (Sigma_a c_i)^T
    v = np.einsum("kp,kp->k", Sc, C_end)  # c_i^T Sigma_a c_i > 0
    g = Sc / v[:, None]
    resid = x @ C_end.T - 1.0  # (S, K)
    alphas = x[None, :, :] - resid.T[:, :, None] * g[:, None, :]
    m = C_end @ mu_a
    log_end = float(np.sum(-0.5 * (LOG2PI + np.log(v) + (1.0 - m) ** 2 / v)))
    return alphas, log_end


def _plane(c: np.ndarray):
    """A point a0 with c^T a0 = 1 and an orthonormal basis B (P, P - 1) of the plane c^T x = 0."""
    P = c.shape[0]
    q, _ = np.linalg.qr(np.concatenate([c[:, None], np.eye(P)], axis=1))
    return c / float(c @ c), q[:, 1:P]


def _defensive_draws(mu_a, Sigma_a, eps, C_end, local, *, inflate: float = 2.0,
                     floor: float = 0.05):
    """Per-demo importance draws on the end hyperplanes from a defensive mixture.

    For demo i the target is the conditional prior p_i(alpha) = N(alpha; mu_a, Sigma_a | c_i^T
    alpha = 1) times the likelihood. The first half of the S draws comes from p_i itself, the
    second from a local Gaussian around the last posterior of demo i (its covariance times
    ``inflate``^2 plus ``floor``^2 times p_i's, so a degenerate posterior still spreads), both in
    the hyperplane's coordinates u (alpha = a0_i + B_i u). The importance weights p_i / q_i use
    the mixture q_i = (S1 p_i + S2 local_i) / S (balance heuristic), so p_i / q_i <= S / S1: no
    draw can carry an unbounded weight, and the prior half keeps the search global while the
    local half resolves a posterior far narrower than the prior (which a fixed number of prior
    draws cannot, and which biases Sigma_w up and Sigma_alpha down).

    Returns
    -------
    alphas : (K, S, P), log_ratio : (K, S) log p_i - log q_i, log_end : float (see
    `_constrained_draws`)
    """
    K, P = C_end.shape
    S = eps.shape[0]
    S1 = max(1, S // 2)
    m_loc, V_loc = local
    alphas = np.empty((K, S, P))
    log_ratio = np.empty((K, S))
    log_end = 0.0
    e = eps[:, :P - 1]
    for i in range(K):
        c = C_end[i]
        a0, B = _plane(c)
        Sc = Sigma_a @ c
        v = float(c @ Sc)
        log_end += -0.5 * (LOG2PI + np.log(v) + (1.0 - float(c @ mu_a)) ** 2 / v)
        mu_c = mu_a + Sc * (1.0 - float(c @ mu_a)) / v  # conditional mean (on the plane)
        S_c = symmetrize(Sigma_a - np.outer(Sc, Sc) / v)
        mp, Cp = B.T @ (mu_c - a0), symmetrize(B.T @ S_c @ B)  # p_i in u coordinates
        ml = B.T @ (m_loc[i] - a0)
        Cl = symmetrize(inflate ** 2 * (B.T @ V_loc[i] @ B) + floor ** 2 * Cp)
        Lp = chol(Cp, what="conditional phase covariance")
        Ll = chol(Cl, what="local phase proposal covariance")
        u = np.concatenate([mp + e[:S1] @ Lp.T, ml + e[S1:] @ Ll.T])  # (S, P - 1)
        lp = _log_mvn(u, mp, Cp)
        lq = np.logaddexp(np.log(S1 / S) + lp, np.log((S - S1) / S) + _log_mvn(u, ml, Cl)) \
            if S > S1 else lp
        alphas[i] = a0 + u @ B.T
        log_ratio[i] = lp - lq
    return alphas, log_ratio, log_end


def em_multi(demos: list[np.ndarray], dt: float, basis, phase, mu0, Sigma0, noise0, mu_a0, Sigma_a0,
             *, target_var, kappa, noise_fixed, noise_floor, max_iter, tol, n_phase_samples, rng,
             alpha_var_floor, proposal: str = "posterior", proposal_scale: float = 0.5) -> EMResult:
    """EM of eq. (12)-(18): alternate an EM for {mu_w, Sigma_w} and one for {mu_alpha, Sigma_alpha}.

    Phase samples: S standard-normal draws eps_j are made once (common random numbers), so the
    Monte Carlo objective changes smoothly with the parameters.
    - proposal="prior" (the paper): alpha_j = mu_alpha + L_alpha eps_j for every demo, and
      p(alpha_j | D_i) is proportional to p(D_i | alpha_j) (eq. 19, footnote 4).
    - proposal="posterior" (default, beyond the paper): from the second iteration on, demo i gets
      its own samples alpha_ij = E[alpha | D_i] + c L_alpha eps_j (c = proposal_scale) and the
      self-normalised importance weights p(alpha_ij | D_i) ~ p(D_i | alpha_ij) N(alpha_ij; mu_alpha,
      Sigma_alpha) / q_i(alpha_ij). With peaked likelihoods and few prior samples the paper's
      version lets every demo choose the nearest of S shared samples, which biases mu_alpha and
      shrinks Sigma_alpha; the per-demo proposal follows each demo's phase.
    - proposal="constrained" (the default of `ProMP`): a whole demo reaches Z = 1 at its last
      row (the assumption of eq. 1), so alpha_i lies on the hyperplane c_i^T alpha = 1
      (`end_constraints`). The first iteration draws exactly from N(mu_alpha, Sigma_alpha)
      conditioned on it (`_constrained_draws`, weights = likelihoods as in eq. 19); later ones
      from a defensive mixture of that conditional prior and a local Gaussian around the demo's
      last posterior (`_defensive_draws`). The objective then includes log p(c_i^T alpha = 1),
      and the iterations stop once the objective no longer rises by more than twice its Monte
      Carlo standard error. Eq. (16)-(18) are unchanged: they are the exact M-step for this
      model (alpha_i ~ N(mu_alpha, Sigma_alpha), the demo's end an observation of alpha_i).
      `ProMP.fit` starts this variant from `register_phases`.
    The objective (history) sum_i log mean_j [p(D_i | alpha_ij) p(alpha_ij) / q_i(alpha_ij)] is a
    Monte Carlo estimate of eq. (2) and is not guaranteed to increase.
    """
    rng = as_rng(rng)
    mu, Sigma, noise = mu0, Sigma0, noise0
    mu_a, Sigma_a = mu_a0, Sigma_a0
    K = len(demos)
    S = int(n_phase_samples)
    P = mu_a.shape[0]
    hist, dhist = [], []
    it = 0
    converged = False
    post_alpha = None
    local = None  # per-demo (mean (K, P), cov (K, P, P)) of the last alpha posterior (constrained)
    eps = rng.standard_normal((S, P))

    # eq. (1) generalised: a whole demo reaches Z = 1 at its last row, so its alpha lies on the
    # hyperplane c_i^T alpha = 1 with c_i = dt sum_{k < T_i - 1} phi(k dt) (Euler sum of eq. 11)
    C_end = np.stack([dt * phase.phi(np.arange(Y.shape[0] - 1) * dt).sum(axis=0) for Y in demos]) \
        if proposal == "constrained" else None  # (K, P)

    def stats_for(alphas):  # alphas (K, S, P); index i * S + j
        out = []
        for i, Y in enumerate(demos):
            Z = phase.z(alphas[i], Y.shape[0], dt)  # (S, T_i)
            Psi = basis(Z)  # (S, T_i, N)
            for j in range(S):
                out.append(demo_stats(Psi[j], Y))
        return out

    while True:
        La = chol(Sigma_a, what="phase covariance Sigma_alpha")
        log_end = 0.0
        if proposal == "constrained":
            if local is None:  # exact draws from p(alpha | c_i^T alpha = 1): weights = likelihoods
                alphas, log_end = _constrained_draws(mu_a, Sigma_a, La, eps, C_end)
                log_ratio = np.zeros((K, S))
            else:
                alphas, log_ratio, log_end = _defensive_draws(mu_a, Sigma_a, eps, C_end, local)
        elif proposal == "prior" or post_alpha is None:
            alphas = np.broadcast_to(mu_a + eps @ La.T, (K, S, P)).copy()
            log_ratio = np.zeros((K, S))  # samples from the prior: p / q = 1
        else:
            scale = proposal_scale
            alphas = post_alpha[:, None, :] + scale * (eps @ La.T)[None]
            log_q = _log_mvn(alphas - post_alpha[:, None, :], np.zeros(P), scale ** 2 * Sigma_a)
            log_ratio = _log_mvn(alphas, mu_a, Sigma_a) - log_q
        alphas = phase.clip_samples(alphas, phase.t_max)
        st = stats_for(alphas)
        mus, covs, ll = e_step(st, mu, Sigma, noise, need_cov=True)  # eq. (12), (13)
        lw = ll.reshape(K, S) + log_ratio
        lse = logsumexp(lw, axis=1)
        data_ll = float(np.sum(lse - np.log(S))) + log_end
        dhist.append(data_ll)
        hist.append(data_ll + log_prior_sigma(Sigma, target_var, kappa))
        if proposal == "constrained" and tol is not None and len(hist) >= 3:
            # Monte Carlo objective: stop once it no longer rises by more than twice its Monte
            # Carlo standard error (delta method: var log mean_j w_ij ~ 1/ESS_i - 1/S per demo).
            # Beyond that the iterations only random-walk along directions the data do not
            # determine (a warp common to all demos is absorbed by mu_w).
            wn = np.exp(lw - lse[:, None])
            se = float(np.sqrt(np.sum(np.maximum(1.0 / np.sum(wn * wn, axis=1) - 1.0 / S, 0.0))))
            mc_stop = hist[-1] - hist[-2] <= 2.0 * se
        else:
            mc_stop = False
        if has_converged(hist, tol) or mc_stop or it >= max_iter:
            converged = has_converged(hist, tol) or mc_stop
            if post_alpha is None:  # no alpha-EM step ran (max_iter = 0)
                post_alpha = np.einsum("ij,ijp->ip", np.exp(lw - lse[:, None]), alphas)
            break
        resp = np.exp(lw - lse[:, None])  # p(alpha_j | D_i), eq. (19)
        mu, Sigma, noise = m_step(st, mus, covs, resp.ravel(), target_var=target_var, kappa=kappa,
                                  noise_fixed=noise_fixed, noise_floor=noise_floor, n_groups=K)  # (14), (15)
        # recompute p(alpha_j | D_i) under the new {mu_w, Sigma_w}, then the EM for alpha
        _, _, ll2 = e_step(st, mu, Sigma, noise, need_cov=False)
        lw2 = ll2.reshape(K, S) + log_ratio
        resp = np.exp(lw2 - logsumexp(lw2, axis=1)[:, None])
        post_alpha = np.einsum("ij,ijp->ip", resp, alphas)  # eq. (16), (K, P)
        if proposal == "constrained":
            dv = alphas - post_alpha[:, None, :]
            local = (post_alpha, np.einsum("ij,ijp,ijq->ipq", resp, dv, dv))
        mu_a = post_alpha.mean(axis=0)  # eq. (17)
        dev = alphas - mu_a  # (K, S, P)
        Sigma_a = np.einsum("ij,ijp,ijq->pq", resp, dev, dev) / K  # eq. (18)
        Sigma_a = symmetrize(Sigma_a) + alpha_var_floor * np.eye(P)
        it += 1
    return EMResult(mu=mu, Sigma=Sigma, noise=noise, history=hist, data_history=dhist, n_iter=it,
                    converged=converged, mu_alpha=mu_a, Sigma_alpha=Sigma_a, alphas=post_alpha)


def end_constraints(demos: list[np.ndarray], dt: float, phase) -> np.ndarray:
    """c_i with c_i^T alpha = z(last row of demo i) under eq. (11)'s Euler sum, shape (K, P).

    A whole demo reaches Z = 1 at its last row (the assumption behind eq. 1), so its phase
    parameters lie on the hyperplane c_i^T alpha = 1.
    """
    return np.stack([dt * phase.phi(np.arange(Y.shape[0] - 1) * dt).sum(axis=0) for Y in demos])


def register_phases(demos: list[np.ndarray], dt: float, basis, phase, alphas0: np.ndarray, *,
                    ridge: float, n_rounds: int = 5, min_rate: float = 0.05) -> np.ndarray:
    """Initial phase parameters of a MultiPhase EM by registration to the mean shape.

    Starting from the constant rates of eq. (1), the EM's first E-step sees a Sigma_w fitted to
    those alignments: it has absorbed the demos' speed differences as shape differences, so the
    likelihood p(D_i | alpha) peaks at the constant rates and the EM stays there (Sigma_alpha
    collapses onto the constant-rate direction). Registration (template alignment, as in
    functional-data registration) breaks that loop: each round fits ridge least-squares weights
    under the current phases, takes their mean as the template, and moves each demo's alpha on
    its end hyperplane c_i^T alpha = 1 (`end_constraints`) to the minimum of the squared residual
    between the demo and the template (observed entries, each DoF scaled by its variance).

    Parameters
    ----------
    demos : list of (T_i, D) arrays, NaN = unobserved
    dt : float, step (s)
    basis, phase : GaussianBasis, MultiPhase
    alphas0 : (K, P) starting parameters on the hyperplanes (the constant rates)
    ridge : float, relative ridge of the least-squares fits
    n_rounds : int, template / alignment rounds
    min_rate : float, every parameter is kept >= min_rate * the demo's constant rate (the phase
        must advance)

    Returns
    -------
    alphas : (K, P) registered parameters, each on its demo's hyperplane
    """
    import scipy.optimize

    K, P = alphas0.shape
    C = end_constraints(demos, dt, phase)
    scale = 1.0 / np.maximum(np.nanvar(np.concatenate(demos), axis=0), 1e-12)  # (D,)
    masks = [~np.isnan(Y) for Y in demos]
    Y0s = [np.where(mk, Y, 0.0) for mk, Y in zip(masks, demos)]
    # an orthonormal basis B_i of each hyperplane's directions: alpha = a0_i + B_i u
    Bs = []
    for c in C:
        q, _ = np.linalg.qr(np.concatenate([c[:, None], np.eye(P)], axis=1))
        Bs.append(q[:, 1:P])
    alphas = np.array(alphas0, dtype=float)
    D = demos[0].shape[1]
    N = basis.n_basis
    for _ in range(n_rounds):
        stats = [demo_stats(basis(phase.z(a, Y.shape[0], dt)[0]), Y) for a, Y in zip(alphas, demos)]
        W = init_from_lstsq(stats, ridge=ridge)
        tmpl = W.mean(axis=0).reshape(D, N).T  # (N, D)
        new = alphas.copy()
        for i, Y in enumerate(demos):
            a0, B, lo = alphas[i], Bs[i], min_rate * float(alphas0[i].mean())

            def cost(u, a0=a0, B=B, i=i, lo=lo):
                a = a0 + B @ u
                if np.any(a < lo):
                    return 1e300
                r = (basis(phase.z(a, demos[i].shape[0], dt)[0]) @ tmpl - Y0s[i]) * masks[i]
                return float(np.sum(r * r * scale))

            res = scipy.optimize.minimize(cost, np.zeros(P - 1), method="Nelder-Mead",
                                          options={"xatol": 1e-4 * lo / min_rate, "fatol": 1e-10,
                                                   "initial_simplex": None, "maxiter": 200 * P})
            if res.fun < cost(np.zeros(P - 1)):
                new[i] = a0 + B @ res.x
        alphas = new
    return alphas
