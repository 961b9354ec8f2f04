"""Held-out prediction for the calibration (`handover_sim.promp.calibrate`): the phase grid's
quadrature, the sufficient statistics of held-out prefixes, the factorised phase posteriors and
predictive moments of eq. (19)-(26), and the scores of held-out predictions.

`calibrate` searches the observation model of inference (noise, prior strength); `scorer.HeldOutScorer`
holds the held-out demos and scores a candidate with the numerics here. Numbers and equations: the
module docstring of `handover_sim.promp.calibrate`.
"""

from __future__ import annotations

import functools
import math
import threading

import numpy as np
from scipy.linalg import blas, lapack, solve_triangular

from handover_sim.promp import learn
from handover_sim.promp._lapack import potrf_lower
from handover_sim.promp._threads import per_item
from handover_sim.promp.gaussian import chol, logdet_from_chol, symmetrize

__all__ = ["phase_grid", "weight_moments", "scatter", "shrunk", "stats_grid", "prior_terms", "posteriors",
           "kept_moments", "kept_mean", "lse", "prefix_log_mse", "band_factor", "block_idx"]

LOG2PI = float(np.log(2.0 * np.pi))
GRID_SPAN = 3.0  # the phase grid covers mean +- GRID_SPAN std of the phase prior (and the demos)
MSE_FLOOR = 1e-12  # (units of v_d) a prefix predicted exactly does not score +inf
CHUNK = 48  # posterior precisions built per chunk (small enough to stay in cache)
#: bordered precisions of at least this many rows are factorised on the threads of `_threads.per_item`.
#: `python scripts/bench_threads.py --calibration 2 3 4 7` (one and two threads in turn, the proxy
#: with D DoFs, 20 D + 1 rows): two threads gave x1.14-1.35 the wall rate of one from 61 rows (D = 3)
#: on, but at 41 rows (D = 2) x1.11-1.18 in some runs and x0.87-0.93 (slower, for ~1.4x the CPU) in
#: others (the shared machine's load varied between those runs)
MIN_PARALLEL_ROWS = 61
_potrf = potrf_lower  # LAPACK dpotrf "L" in place on a column-major stack (info per matrix)


def phase_grid(mean: float, var: float, n: int, *, a_min: float, span=None):
    """Evenly spaced phase parameters over the prior's support, with quadrature weights.

    The grid covers mean +- 3 std (and the interval ``span``, e.g. the demos' alphas), cut below at
    ``a_min``. As samples of eq. (19) they carry log importance weights log p(alpha_j) - log q with
    q the uniform density on the grid's interval, so that the weights and the evidence mean_j
    p(D | alpha_j) p(alpha_j) / q (eq. 20) are the trapezoid-free midpoint quadrature of the integrals.

    Parameters
    ----------
    mean, var : float, the Gaussian phase prior N(mean, var) (var > 0)
    n : int, number of grid points (>= 1; 1 gives the mean)
    a_min : float, smallest allowed alpha (1 / longest duration)
    span : (lo, hi), optional, an interval the grid must cover too

    Returns
    -------
    alphas : (n, 1), log_iw : (n,)
    """
    sd = math.sqrt(var)
    if n == 1:
        return np.array([[max(mean, a_min)]]), np.zeros(1)
    lo, hi = mean - GRID_SPAN * sd, mean + GRID_SPAN * sd
    if span is not None:
        lo, hi = min(lo, span[0]), max(hi, span[1])
    lo = max(lo, a_min)
    hi = max(hi, lo * (1 + 1e-6))
    a = np.linspace(lo, hi, n)
    log_iw = -0.5 * (a - mean) ** 2 / var - 0.5 * math.log(2 * math.pi * var) + math.log(hi - lo)
    return a[:, None], log_iw


def weight_moments(stats, mu, Sigma, noise):
    """Posterior mean (K, D N) and covariance (K, D N, D N) of each demo's weights, eq. (7)-(8)."""
    mus, covs, _ = learn.e_step(stats, mu, Sigma, noise, need_cov=True)
    return mus, covs


def scatter(mus: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """S = 1/K sum_i [(mu_i - mu)(mu_i - mu)^T + Sigma_i], the M-step's moment (eq. 10)."""
    E = mus - mus.mean(axis=0)
    return symmetrize((E.T @ E + covs.sum(axis=0)) / mus.shape[0])


def shrunk(S: np.ndarray, target_var: np.ndarray, K: int, kappa: float) -> np.ndarray:
    """Sigma(kappa) = (K S + kappa T) / (K + kappa), T = block-diag(v_d I_N) (MAP form of eq. 10)."""
    D = target_var.shape[0]
    N = S.shape[0] // D
    X = K * S
    X[np.diag_indices_from(X)] += kappa * np.repeat(np.asarray(target_var, dtype=float), N)  # + kappa T
    return symmetrize(X / (K + kappa))


def stats_grid(Psi: np.ndarray, Y: np.ndarray):
    """Sufficient statistics of Y (T, o) under every grid phase: Psi (G, T, N).

    Returns A (G, o, N, N), b (G, o, N), c (o,), n (o,)."""
    mask = ~np.isnan(Y)
    Y0 = np.where(mask, Y, 0.0)
    G, _, N = Psi.shape
    o = Y.shape[1]
    A = np.empty((G, o, N, N))
    cache = {}
    for d in range(o):
        key = mask[:, d].tobytes()
        if key not in cache:
            Pm = Psi[:, mask[:, d]]
            cache[key] = np.matmul(np.swapaxes(Pm, 1, 2), Pm)
        A[:, d] = cache[key]
    b = np.einsum("gtn,td->gdn", Psi, Y0)
    return A, b, np.sum(Y0 * Y0, axis=0), mask.sum(axis=0).astype(float)


def prior_terms(st, mu_o):
    """The parts of a prefix's statistics that depend on its prior mean only (neither on the noise
    nor on kappa), for eq. (21)-(22): (A, b - A m, r, n, b) with m = mu_o (o N,) per DoF and
    r = c - 2 m.b + m.A m, the residual of Y about the prior mean's trajectory (G, o)."""
    A, b, c, n = st
    o, N = b.shape[1], b.shape[2]
    m = mu_o.reshape(o, N)
    Am = np.einsum("gknm,km->gkn", A, m)
    r = c[None] - 2.0 * np.einsum("kn,gkn->gk", m, b) + np.einsum("kn,gkn->gk", m, Am)
    return A, b - Am, r, n, b


def posteriors(Lam, logdet_S, A, bm, r, n, noise, work=None, select=None):
    """log p(Y | alpha_g) (eq. 20-22) of a batch of prefixes at every grid phase g, and the
    Cholesky factors of their weights' posterior precisions (eq. 12), information form as
    `learn.e_step`.

    Lam (B, oN, oN) prior precisions, logdet_S (B,) their covariances' log-determinants,
    A (B, G, o, N, N), bm (B, G, o, N), r (B, G, o), n (B, o) of `prior_terms`, noise (o,).

    One factorisation gives both: the Cholesky factor of [[P, u], [u^T, g]] with P the posterior
    precision, u = (b - A m) / noise and g > u^T P^-1 u is [[L, 0], [y^T, d]] with L L^T = P and
    y = L^-1 u, so the quadratic form of eq. (22) is sum_k r_k / noise_k - y^T y. g = 2 sum_k
    r_k / noise_k + 1 exceeds u^T P^-1 u (= sum_k r_k / noise_k minus that quadratic form, >= 0).
    The bordered matrices of a chunk of prefixes are built in column-major order (`_lapack`'s
    layout) in a scratch array that stays in cache, and factorised there in place (LAPACK dpotrf,
    "L"); only the factors asked for are copied out.
    ``work``: a dict the caller keeps across calls, for the scratch arrays (fresh ones of this size
    cost page faults on every call).
    ``select``: ``select(b, ll_b)`` -> the grid points (int array) whose factors prefix b needs,
    or None for none, called once per prefix with its row ll_b (G,) of ll; default: all of them.
    Returns ll (B, G) and per prefix the factors' transposes L^T (k, oN, oN) at its selected
    points (C-contiguous; their upper triangles hold L^T, their strict lower triangles other
    values), or None.
    """
    B, G, o, N = bm.shape
    oN = o * N
    ll = np.empty((B, G))
    Ls = [None] * B
    step = max(1, CHUNK // G)
    work = {} if work is None else work
    shape = (min(step, B), G, oN + 1, oN + 1)
    starts = list(range(0, B, step))

    def scratch():
        """This thread's scratch arrays (one pair per thread: the chunks may run on two)."""
        key = threading.get_ident()
        F = work.get(("F", key))
        if F is None or F.shape[1:] != shape[1:] or F.shape[0] < shape[0]:
            work[("F", key)] = F = np.empty(shape)
            work[("tmp", key)] = np.empty(shape[:2] + (N, N))
        return F, work[("tmp", key)]

    def chunk(ci):
        """The prefixes c0..c1-1: their bordered matrices built, factorised, their ll and factors."""
        c0 = starts[ci]
        c1 = min(B, c0 + step)
        F_all, tmp_all = scratch()
        tmp = tmp_all[:c1 - c0]
        F = F_all[:c1 - c0]  # F[i, g] = the bordered matrix transposed (its column-major storage)
        P = np.swapaxes(F, 2, 3)  # the bordered matrices, written through their transposes
        P[:, :, :oN, :oN] = Lam[c0:c1, None]
        for k in range(o):
            np.divide(A[c0:c1, :, k], noise[k], out=tmp)
            P[:, :, k * N:(k + 1) * N, k * N:(k + 1) * N] += tmp  # eq. (12)
        u = (bm[c0:c1] / noise[None, None, :, None]).reshape(c1 - c0, G, oN)
        rq = np.sum(r[c0:c1] / noise, axis=2)
        P[:, :, oN, :oN] = u  # the lower triangle only: Cholesky (LAPACK dpotrf, "L") reads no other
        P[:, :, oN, oN] = 2.0 * rq + 1.0
        flat = F.view()
        flat.shape = (-1, oN + 1, oN + 1)  # a view of the chunk, never a copy
        info = _potrf(flat)  # P[i, g] = its factor [[L, 0], [y^T, d]] in its lower triangle
        for i, g in zip(*np.nonzero(info.reshape(c1 - c0, G))):
            Pp = Lam[c0 + i].copy()  # the posterior precision again (as above): dpotrf overwrote it
            for k in range(o):
                Pp[k * N:(k + 1) * N, k * N:(k + 1) * N] += A[c0 + i, g, k] / noise[k]
            L1 = chol(Pp, what="posterior precision in calibration")  # jitter, warned
            P[i, g, :oN, :oN] = L1
            P[i, g, oN, :oN] = solve_triangular(L1, u[i, g], lower=True, check_finite=False)
        L, y = P[:, :, :oN, :oN], P[:, :, oN, :oN]
        quad = rq - np.sum(y * y, axis=2)
        logdet = np.sum(n[c0:c1] * np.log(noise), axis=1)[:, None] + logdet_S[c0:c1, None] + logdet_from_chol(L)
        ll[c0:c1] = -0.5 * (np.sum(n[c0:c1], axis=1)[:, None] * LOG2PI + logdet + quad)  # eq. (21)-(22)
        for i in range(c1 - c0):
            pts = np.arange(G) if select is None else select(c0 + i, ll[c0 + i])
            Ls[c0 + i] = None if pts is None else F[i, pts, :oN, :oN]  # fancy indexing: a copy

    # the chunks on the threads of `_threads.per_item` (dpotrf runs without the GIL), each in
    # cache-sized scratch of its own; every chunk writes its own rows, so the results are the
    # plain loop's bit for bit. Only from MIN_PARALLEL_ROWS rows on: smaller factorisations are
    # too short beside the numpy work around them, which holds the GIL
    per_item(chunk, len(starts), parallel=oN + 1 >= MIN_PARALLEL_ROWS)
    return ll, Ls


def kept_moments(Lt, keep, h0, b, noise, J):
    """J m (g, M) and Z^T (g, M, oN), Z = L^-1 J^T, at the grid points ``keep`` (g,), with m the
    posterior mean of the weights (eq. 13) and L the Cholesky factors of their posterior
    precisions P (eq. 12), given as their transposes Lt (g, oN, oN) (upper triangles; the strict
    lower ones are not read), as `posteriors` returns them: J m = J P^-1 h = Z^T L^-1 h and
    J C J^T = Z^T Z with C = P^-1.
    L^-T by LAPACK's triangular inversion (dtrtri, "U", of L^T), then Z^T = J L^-T in one batched
    product.

    h0 = Lam mu_o (oN,), b (G, o, N) of `stats_grid`, noise (o,), J (M, oN)."""
    g = keep.size
    h = h0 + (b[keep] / noise[None, :, None]).reshape(g, -1)  # eq. (13)
    LiT = np.empty(Lt.shape)
    for x in range(g):
        inv, info = lapack.dtrtri(Lt[x], lower=0)  # (L^T)^-1 = L^-T, from L^T's upper triangle
        if info != 0:
            raise np.linalg.LinAlgError(f"dtrtri failed (info {info}) on a posterior precision factor")
        LiT[x] = inv
    np.copyto(LiT, 0.0, where=_strict_lower(LiT.shape[1]))  # dtrtri left the rest of Lt there
    Zt = np.matmul(J, LiT)  # (L^-1 J^T)^T
    Lh = np.einsum("gji,gj->gi", LiT, h)  # L^-1 h
    return np.einsum("gmk,gk->gm", Zt, Lh), Zt


def kept_mean(Lt, keep, h0, b, noise, J):
    """J m (g, M) alone at the grid points ``keep``, m = P^-1 h the posterior mean of the weights
    (eq. 13), by two triangular solves per point with the factors of `posteriors` (L y = h, then
    L^T m = y; BLAS dtrsv on the upper triangles of ``Lt``, which hold L^T): what a score of the
    predicted mean alone needs, without the L^-1 J^T of `kept_moments` (the predicted variance's,
    most of its cost). Arguments as `kept_moments`; equal to its J m up to rounding."""
    g = keep.size
    h = h0 + (b[keep] / noise[None, :, None]).reshape(g, -1)  # eq. (13)
    m = np.empty_like(h)
    for x in range(g):
        y = blas.dtrsv(Lt[x], h[x], lower=0, trans=1)  # (L^T)^T y = h
        m[x] = blas.dtrsv(Lt[x], y, lower=0, trans=0)  # L^T m = y
    return m @ J.T


@functools.lru_cache(maxsize=8)
def _strict_lower(n: int) -> np.ndarray:
    """The mask (n, n) of an (n, n) matrix's strict lower triangle."""
    return np.tril(np.ones((n, n), dtype=bool), -1)


def lse(x: np.ndarray) -> float:
    """log sum exp of a 1-D array (stable; numpy only, the hot loops call it thousands of times)."""
    m = float(np.max(x))
    return m + math.log(float(np.sum(np.exp(x - m)))) if np.isfinite(m) else m


def prefix_log_mse(pred, v_t: np.ndarray, n_pred: int) -> np.ndarray:
    """The ``criterion="mean"`` score per held-out demo (see `handover_sim.promp.calibrate`): minus the sum
    over its prefixes of n_p log MSE_p, MSE_p the squared error of the predicted mean over prefix
    p's n_p predicted target values, each in units of its DoF's v_d (``v_t``); divided by the
    ``n_pred`` predicted values of all demos and times their number, so that the mean over demos is
    the score per predicted value (as the log score's).

    ``pred``: per held-out demo, a list of (e2, A, tg) per prefix: squared errors (rows, targets),
    predicted variances (unused here) and the mask of scored entries.
    """
    tot = np.zeros(len(pred))
    for f_i, res in enumerate(pred):
        for e2, _A, tg in res:
            n = int(np.count_nonzero(tg))
            if n:
                mse = float(np.sum(np.where(tg, e2 / v_t, 0.0))) / n
                tot[f_i] -= n * math.log(max(mse, MSE_FLOOR))
    return tot / max(n_pred, 1) * len(pred)


def band_factor(pred, cols, nt: np.ndarray) -> float:
    """The factor c on the predicted variance of the target columns ``cols`` (see "The band of the
    observed DoFs" in `handover_sim.promp.calibrate`): the mean over the held-out entries of those columns
    of e^2 / (A + nt), the ratio of squared error to predicted variance, which maximises their
    Gaussian log score over c (1 without such entries; at least MSE_FLOOR).

    ``pred``: per held-out demo a list of (e2, A, tg) per prefix, (R, nT) each: squared errors,
    predicted variances without the noise, and which entries are scored; ``nt`` (nT,) the noise."""
    tot, n = 0.0, 0
    for res in pred:
        for e2, A, tg in res:
            t = tg[:, cols]
            tot += float(np.sum(e2[:, cols][t] / (A[:, cols] + nt[cols])[t]))
            n += int(t.sum())
    return max(tot / n, MSE_FLOOR) if n else 1.0


def block_idx(dims, N):
    return np.concatenate([d * N + np.arange(N) for d in dims])
