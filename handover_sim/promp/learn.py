"""Learning a ProMP from demonstrations with missing entries.

- `fit_lstsq`: ridge least squares per demo on its observed rows, then a Gaussian over the weights
  (the paper's linear-regression baseline, Sec. IV-A.1).
- `em_single`: the EM of eq. (7)-(10) with a fixed phase per demo; every demo contributes only its
  observed entries.
- `learn_phase.em_multi` (its own module): the EM of eq. (12)-(18) with sampled phase vectors
  alpha_j and responsibilities p(alpha_j | D_i), on the E- and M-steps here.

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
    chol, inv_from_chol, logdet_from_chol, symmetrize)

__all__ = ["DemoStats", "demo_stats", "fit_lstsq", "init_from_lstsq", "em_single", "e_step", "m_step",
           "EMResult", "EM_KAPPA", "has_converged"]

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


def has_converged(history: list, tol: float | None) -> bool:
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
        if has_converged(hist, tol) or it >= max_iter:
            converged = has_converged(hist, tol)
            break
        mu, Sigma, noise = m_step(stats, mus, covs, ones, target_var=target_var, kappa=kappa,
                                  noise_fixed=noise_fixed, noise_floor=noise_floor, n_groups=K)
        it += 1
    return EMResult(mu=mu, Sigma=Sigma, noise=noise, history=hist, data_history=dhist,
                    n_iter=it, converged=converged)
