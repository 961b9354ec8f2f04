"""Learning a ProMP from demonstrations with missing entries.

- `fit_lstsq`: ridge least squares per demo on its observed rows, then a Gaussian over the weights
  (the paper's linear-regression baseline, Sec. IV-A.1).
- `em_single`: the EM of eq. (7)-(10) with a fixed phase per demo; every demo contributes only its
  observed entries.
- `em_multi`: the EM of eq. (12)-(18) with sampled phase vectors alpha_j and responsibilities
  p(alpha_j | D_i).

Model (per DoF d, weights w = [w_1; ...; w_D], w_d in R^N): y_{k,d} = psi(z(k dt))^T w_d + eps,
eps ~ N(0, sigma_d^2), w ~ N(mu_w, Sigma_w). Everything the EM needs from a demo is its sufficient
statistics per DoF: A_d = Psi_d^T Psi_d, b_d = Psi_d^T y_d, c_d = y_d^T y_d, n_d (observed rows only).

Regularisation of Sigma_w (K demos < D N weights): a conjugate inverse-Wishart-type prior
log p(Sigma_w) = -kappa/2 (log|Sigma_w| + tr(T Sigma_w^{-1})), T = block-diag(v_d I_N), turns the
M-step (10) into the MAP update Sigma_w = (K S + kappa T) / (K + kappa): kappa pseudo-demos of
isotropic per-DoF spread. v_d is the mean per-weight variance of DoF d in the initial least-squares
fit, fixed before the EM so that the penalised likelihood is what the EM increases monotonically.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg.lapack as lapack

from handover_sim.errors import NumericalError
from handover_sim.promp._lapack import potrf_lower, potri_lower
from handover_sim.promp._threads import MIN_ROWS, per_item
from handover_sim.promp.gaussian import (
    as_rng, chol, inv_from_chol, logdet_from_chol, logsumexp, symmetrize)

__all__ = ["DemoStats", "demo_stats", "fit_lstsq", "init_from_lstsq", "em_single", "em_multi",
           "e_step", "EMResult", "EM_KAPPA"]

EM_KAPPA = 1.0  # the EM's prior strength kappa when the model's cov_prior is not given
LOG2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class DemoStats:
    """Sufficient statistics of one demo (or one demo under one phase sample).

    A : (D, N, N) Psi_d^T Psi_d over the observed rows of DoF d
    b : (D, N)    Psi_d^T y_d
    c : (D,)      y_d^T y_d
    n : (D,)      number of observed rows of DoF d
    """

    A: np.ndarray
    b: np.ndarray
    c: np.ndarray
    n: np.ndarray


def demo_stats(Psi: np.ndarray, Y: np.ndarray) -> DemoStats:
    """Sufficient statistics of a demo.

    Parameters
    ----------
    Psi : (T, N) basis at the demo's phase for each row (eq. 4)
    Y : (T, D) observations, NaN = unobserved
    """
    mask = ~np.isnan(Y)
    Y0 = np.where(mask, Y, 0.0)
    D = Y.shape[1]
    N = Psi.shape[1]
    A = np.empty((D, N, N))
    # DoFs sharing the same observation pattern share A (the common case: whole rows missing)
    cols = {}
    for d in range(D):
        key = mask[:, d].tobytes()
        if key not in cols:
            Pm = Psi[mask[:, d]]
            cols[key] = Pm.T @ Pm
        A[d] = cols[key]
    b = Psi.T @ Y0  # (N, D)
    return DemoStats(A=A, b=np.ascontiguousarray(b.T), c=np.sum(Y0 * Y0, axis=0),
                     n=mask.sum(axis=0).astype(float))


def _blocks_add(P: np.ndarray, A: np.ndarray, scale: np.ndarray) -> None:
    """P[block d, block d] += A[d] * scale[d] in place; P (D N, D N), A (D, N, N)."""
    D, N = A.shape[0], A.shape[1]
    for d in range(D):
        P[d * N:(d + 1) * N, d * N:(d + 1) * N] += A[d] * scale[d]


def _chol_inv(P: np.ndarray, what: str):
    """(log det P, P^{-1}) for a symmetric PD matrix using LAPACK potrf/potri; jitter fallback.

    Through `_lapack`'s pointers: the f2py wrappers' bits (the same routines on the same
    column-major layout), without the GIL, so that `e_step`'s per-demo posteriors run on threads."""
    a = np.empty((1,) + P.shape)
    a[0] = P.T  # the column-major storage of P (a copy: LAPACK overwrites it)
    if potrf_lower(a)[0] != 0:
        a = np.ascontiguousarray(chol(P, what=what).T)[None]
    logdet = float(logdet_from_chol(a[0].T))  # from the factor's diagonal
    info = potri_lower(a)[0]
    if info != 0:
        raise NumericalError(f"inverting the {what} failed (LAPACK info {info})")
    inv = np.tril(a[0].T)  # potri filled the lower triangle; the upper one still holds P's
    inv = inv + inv.T  # mirror it
    inv[np.diag_indices_from(inv)] *= 0.5
    return logdet, inv


def _residual_terms(st: DemoStats, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per DoF r_d = ||y_d - Psi_d m_d||^2 and c_d = Psi_d^T (y_d - Psi_d m_d); m (D, N)."""
    Am = np.einsum("dnm,dm->dn", st.A, m)
    r = st.c - 2.0 * np.einsum("dn,dn->d", m, st.b) + np.einsum("dn,dn->d", m, Am)
    return r, st.b - Am


def e_step(stats: list[DemoStats], mu: np.ndarray, Sigma: np.ndarray, noise: np.ndarray,
           *, need_cov: bool = True):
    """Posterior over each demo's weights and its marginal log-likelihood.

    Implements eq. (7), (8) (eq. (12), (13) per phase sample) in information form, and
    log p(D_i | theta) of eq. (2) by the matrix determinant lemma:
    log N(y; Psi mu, R + Psi Sigma Psi^T) with |R + Psi Sigma Psi^T| = |R| |Sigma| |P_i|.

    Returns
    -------
    mus : (K, D N), covs : (K, D N, D N) or None, ll : (K,)
    """
    D = noise.shape[0]
    DN = mu.shape[0]
    N = DN // D
    Ls = chol(Sigma, what="weight covariance Sigma_w")
    Lam = inv_from_chol(Ls)
    logdet_S = float(logdet_from_chol(Ls))
    h0 = Lam @ mu
    inv_noise = 1.0 / noise
    mus = np.empty((len(stats), DN))
    covs = np.empty((len(stats), DN, DN)) if need_cov else None
    ll = np.empty(len(stats))
    m = mu.reshape(D, N)
    log_noise = np.log(noise)

    def one(i: int) -> None:
        st = stats[i]
        P = Lam.copy()
        _blocks_add(P, st.A, inv_noise)  # eq. (7): Sigma_wi^{-1} = sigma^-2 Psi^T Psi + Sigma_w^-1
        h = h0 + (st.b * inv_noise[:, None]).ravel()  # eq. (8) right-hand side
        if need_cov:
            ldP, C = _chol_inv(P, "posterior precision of the weights")
            mus[i] = C @ h
            covs[i] = C
            r, cv = _residual_terms(st, m)
            cv = (cv * inv_noise[:, None]).ravel()
            quad = float(np.sum(r * inv_noise)) - float(cv @ C @ cv)
        else:
            Lp, info = lapack.dpotrf(P, lower=1, clean=1)
            if info != 0:
                Lp = chol(P, what="posterior precision of the weights")
            mus[i] = lapack.dpotrs(Lp, h, lower=1)[0]
            r, cv = _residual_terms(st, m)
            cv = (cv * inv_noise[:, None]).ravel()
            y = lapack.dtrtrs(Lp, cv, lower=1)[0]
            quad = float(np.sum(r * inv_noise)) - float(y @ y)
            ldP = float(logdet_from_chol(Lp))
        logdet = float(np.sum(st.n * log_noise)) + logdet_S + ldP
        ll[i] = -0.5 * (float(np.sum(st.n)) * LOG2PI + logdet + quad)  # eq. (2), one demo

    per_item(one, len(stats), parallel=DN >= MIN_ROWS)
    return mus, covs, ll


def log_prior_sigma(Sigma: np.ndarray, target_var: np.ndarray, kappa: float) -> float:
    """log p(Sigma_w) = -kappa/2 (log|Sigma_w| + tr(T Sigma_w^{-1})), up to a constant."""
    if kappa == 0:
        return 0.0
    L = chol(Sigma, what="weight covariance Sigma_w")
    Lam = inv_from_chol(L)
    D = target_var.shape[0]
    N = Sigma.shape[0] // D
    tr = float(np.sum(np.diag(Lam).reshape(D, N) * target_var[:, None]))
    return -0.5 * kappa * (float(logdet_from_chol(L)) + tr)


def m_step(stats: list[DemoStats], mus: np.ndarray, covs: np.ndarray, resp: np.ndarray,
           *, target_var: np.ndarray, kappa: float, noise_fixed: np.ndarray | None,
           noise_floor: np.ndarray, n_groups: int):
    """Weighted M-step: eq. (9)/(14) mean, eq. (10)/(15) covariance with the MAP prior, noise.

    Parameters
    ----------
    stats, mus, covs : per (demo, phase sample) item, flattened, length M
    resp : (M,) responsibilities p(alpha_j | D_i); they sum to K = n_groups (1 per demo)
    """
    wsum = float(np.sum(resp))
    mu = (resp @ mus) / wsum  # eq. (9) / (14)
    E = mus - mu
    S = (E.T @ (E * resp[:, None]) + np.tensordot(resp, covs, axes=1)) / wsum  # eq. (10) / (15)
    K = float(n_groups)
    D = target_var.shape[0]
    N = mu.shape[0] // D
    T = np.kron(np.diag(target_var), np.eye(N))
    Sigma = symmetrize((K * S + kappa * T) / (K + kappa))  # MAP under the inverse-Wishart prior
    if noise_fixed is not None:
        noise = noise_fixed.copy()
    else:
        num = np.zeros(D)
        den = np.zeros(D)
        for st, m, C, r_ in zip(stats, mus, covs, resp):
            r, _ = _residual_terms(st, m.reshape(D, N))
            trace = np.einsum("dnm,dmn->d", st.A,
                              np.stack([C[d * N:(d + 1) * N, d * N:(d + 1) * N] for d in range(D)]))
            num += r_ * (r + trace)
            den += r_ * st.n
        noise = np.maximum(num / np.maximum(den, 1e-300), noise_floor)
    return mu, Sigma, noise


def fit_lstsq(stats: list[DemoStats], *, ridge: float, toward: np.ndarray | None = None):
    """Ridge least-squares weights per demo and DoF on its observed rows.

    w_d = (A_d + lam I)^{-1} (b_d + lam m_d), lam = ridge * max(tr(A_d) / N, 1e-12); m = `toward`
    (default 0, the paper's plain regression baseline).

    Returns
    -------
    W : (K, D N)
    """
    D, N = stats[0].A.shape[0], stats[0].A.shape[1]
    m = np.zeros((D, N)) if toward is None else toward.reshape(D, N)
    W = np.empty((len(stats), D * N))
    I = np.eye(N)
    for i, st in enumerate(stats):
        for d in range(D):
            lam = ridge * max(np.trace(st.A[d]) / N, 1e-12)
            W[i, d * N:(d + 1) * N] = np.linalg.solve(st.A[d] + lam * I, st.b[d] + lam * m[d])
    return W


def init_from_lstsq(stats: list[DemoStats], *, ridge: float):
    """Initial weights for the EM: ridge toward 0, then ridge toward the observedness-weighted mean
    (so weights under a gap start at the population mean, not at 0).

    Returns
    -------
    W : (K, D N)
    """
    W0 = fit_lstsq(stats, ridge=ridge)
    obs = np.stack([np.concatenate([np.diag(a) for a in st.A]) for st in stats])  # (K, D N)
    m0 = np.sum(obs * W0, axis=0) / np.maximum(np.sum(obs, axis=0), 1e-300)
    return fit_lstsq(stats, ridge=ridge, toward=m0)


def gaussian_from_weights(W: np.ndarray, D: int, *, kappa: float, target_var=None):
    """Mean and shrunk covariance of weight vectors W (K, D N): Sigma = (K S + kappa T)/(K + kappa).

    Returns mu (D N,), Sigma (D N, D N), target_var (D,) (v_d = mean diagonal of S's DoF-d block).
    """
    K, DN = W.shape
    N = DN // D
    mu = W.mean(axis=0)
    E = W - mu
    S = E.T @ E / K
    if target_var is None:
        target_var = np.maximum(np.diag(S).reshape(D, N).mean(axis=1), 1e-12)
    T = np.kron(np.diag(target_var), np.eye(N))
    return mu, symmetrize((K * S + kappa * T) / (K + kappa)), target_var


def residual_noise(stats: list[DemoStats], W: np.ndarray, floor: np.ndarray) -> np.ndarray:
    """Per-DoF residual variance of least-squares weights W (K, D N), floored.

    Unbiased for regression: each demo-DoF with n_d > N observed rows contributes n_d - N degrees
    of freedom (a fit of N weights absorbs N of the residuals' dimensions).
    """
    D, N = stats[0].A.shape[0], stats[0].A.shape[1]
    num = np.zeros(D)
    den = np.zeros(D)
    for st, w in zip(stats, W):
        r, _ = _residual_terms(st, w.reshape(D, N))
        ok = st.n > N
        num += np.where(ok, r, 0.0)
        den += np.where(ok, st.n - N, 0.0)
    return np.maximum(num / np.maximum(den, 1e-300), floor)


@dataclass
class EMResult:
    mu: np.ndarray
    Sigma: np.ndarray
    noise: np.ndarray
    history: list
    data_history: list
    n_iter: int
    converged: bool
    mu_alpha: np.ndarray | None = None
    Sigma_alpha: np.ndarray | None = None
    alphas: np.ndarray | None = None


def _converged(history: list, tol: float | None) -> bool:
    if tol is None or len(history) < 2:
        return False
    return abs(history[-1] - history[-2]) <= tol * max(1.0, abs(history[-1]))


def em_single(stats: list[DemoStats], mu0, Sigma0, noise0, *, target_var, kappa, noise_fixed,
              noise_floor, max_iter, tol) -> EMResult:
    """EM of eq. (7)-(10) (single phase parameter per demo, known from eq. (1)).

    history[t] is the penalised objective log p(D | theta_t) + log p(Sigma_t) at the parameters
    entering iteration t (it never decreases); data_history[t] is eq. (2) alone. After the last
    M-step one more E-step evaluates the final parameters, so len(history) = n_iter + 1.
    """
    mu, Sigma, noise = mu0, Sigma0, noise0
    K = len(stats)
    ones = np.ones(K)
    hist, dhist = [], []
    it = 0
    converged = False
    while True:
        mus, covs, ll = e_step(stats, mu, Sigma, noise, need_cov=True)  # E step, eq. (7), (8)
        data_ll = float(np.sum(ll))
        dhist.append(data_ll)
        hist.append(data_ll + log_prior_sigma(Sigma, target_var, kappa))
        if _converged(hist, tol) or it >= max_iter:
            converged = _converged(hist, tol)
            break
        mu, Sigma, noise = m_step(stats, mus, covs, ones, target_var=target_var, kappa=kappa,
                                  noise_fixed=noise_fixed, noise_floor=noise_floor, n_groups=K)
        it += 1
    return EMResult(mu=mu, Sigma=Sigma, noise=noise, history=hist, data_history=dhist,
                    n_iter=it, converged=converged)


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
        if _converged(hist, tol) or mc_stop or it >= max_iter:
            converged = _converged(hist, tol) or mc_stop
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
