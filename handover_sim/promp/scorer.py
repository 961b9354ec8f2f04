"""The held-out score of a candidate observation model, for the calibration (`promp.calibrate`).

`HeldOutScorer` holds a calibration's held-out demos, each with its prior from the other demos
(leave-one-demo-out) and its observed prefixes; `predictions(noise, kappa)` predicts the unobserved
rest of every prefix under the candidate (eq. 19-26, with `heldout`'s factorised posteriors; with
``need_var=False`` the mean alone, which the mean's criterion needs), and the criteria (`per_fold`,
`per_fold_mean`, `profile`, `coverage`) score those predictions.
`calibrate` decides which candidates to score. Numbers and equations: the module docstring of
`handover_sim.promp.calibrate`.
"""

from __future__ import annotations

import numpy as np

from handover_sim.errors import InvalidInputError
from handover_sim.promp.gaussian import chol, inv_from_chol, logdet_from_chol, symmetrize
from handover_sim.promp.heldout import (
    LOG2PI, block_idx, kept_mean, kept_moments, lse, phase_grid, posteriors, prefix_log_mse, prior_terms, shrunk,
    stats_grid)

__all__ = ["HeldOutScorer", "NoCompletePrefixError", "BAND_COVERAGE", "MAX_ROWS", "PROFILE_DECADES", "PRUNE",
           "REFINE_CACHE", "PRED_CACHE"]

BAND_COVERAGE = 0.9545  # P(|x| <= 2 sd) of a Gaussian: the +-2 sd band's nominal coverage
MAX_ROWS = 100  # scored rows per held-out prefix (evenly spaced over the predicted rows)
PROFILE_DECADES = np.arange(-8.0, 4.01, 0.25)  # log10 s of a never-observed target DoF
PRUNE = 1e-10  # posterior mass of the phase grid left out of the predictive moments
REFINE_CACHE = 6  # refined phase grids (with their statistics) kept per held-out prefix
PRED_CACHE = 64  # predictions kept per scorer, so that a revisited candidate is not recomputed (each is small)


class NoCompletePrefixError(InvalidInputError):
    """``evidence="complete"`` left no held-out prefix to score."""


class HeldOutScorer:
    """The held-out demos of one calibration and the predictions of their prefixes per candidate.

    Parameters are `calibrate`'s (its docstring), with ``dims`` and ``tdims`` as tuples, ``fr_of``
    the observed fractions of each demo and ``prof`` the never-observed target DoFs to profile. The phase grids and grid statistics of the
    held-out demos are taken from, or stored in, ``setup`` (they depend on none of the moments).

    Attributes
    ----------
    folds : (F,) the held-out demos considered (all, or ``max_folds`` evenly spaced)
    data : per held-out demo scored, (mu_i, (S_i, T_i), log quadrature weights, prefixes, extra)
    n_pred : int, the predicted target values scored over all held-out prefixes
    n_evals : int, predictions of all held-out prefixes made so far (revisits are cached)
    prof, prof_col : the never-observed target DoFs whose noise is profiled, and their columns
    obs_cols : the columns of the target DoFs that are observed
    """

    def __init__(self, demos, dt, basis, phase, mus, covs, target_var, alphas, *, alpha_floor, a_min, dims,
                 tdims, fr_of, prof, n_grid, max_folds, grid_rounds, fold_moments, setup, evidence, fractions,
                 criterion):
        K = len(demos)
        N = basis.n_basis
        self.dt, self.basis, self.phase, self.a_min = dt, basis, phase, a_min
        self.dims, self.tdims, self.n_grid, self.grid_rounds = dims, tdims, n_grid, grid_rounds
        self.K, self.N = K, N
        self.prof = prof
        self.criterion = criterion  # of the calibration: how `profile` chooses
        self.prof_col = [tdims.index(d) for d in prof]
        self.folds = folds = (np.arange(K) if K <= max_folds
                              else np.unique(np.round(np.linspace(0, K - 1, max_folds)).astype(int)))
        self.oi = oi = block_idx(dims, N)
        self.ti = block_idx(tdims, N)
        self.nT = len(tdims)
        self.obs_cols = obs_cols = [j for j, d in enumerate(tdims) if d in dims]
        self.v = np.asarray(target_var, dtype=float)
        self.v_t = self.v[list(tdims)]
        a = alphas[:, 0]
        sumC = covs.sum(axis=0)
        data = []
        n_pred = 0
        for i in folds:
            rest = np.delete(np.arange(K), i)
            skey = (int(i), n_grid, tuple(fr_of[i]), evidence)
            akey = skey[:3] + ("all",)
            if setup is not None and skey in setup:  # the phase grids and statistics of an earlier call
                lw, items, extra, n_i = setup[skey]
            elif setup is not None and evidence == "complete" and akey in setup:
                # the prefixes of an earlier call on all evidence, those without a gap in their evidence
                lw, items, extra, _ = setup[akey]
                Y = demos[i]
                items = [it for it in items if not np.isnan(Y[:it[4], list(dims)]).any()]
                n_i = sum(int(it[3].sum()) for it in items)
                setup[skey] = (lw, items, extra, n_i)
            else:
                ar = a[rest]
                a_mean, a_var = float(ar.mean()), float(np.var(ar, ddof=1)) + alpha_floor
                g, lw = phase_grid(a_mean, a_var, n_grid, a_min=a_min, span=(float(ar.min()), float(ar.max())))
                lw = lw - lse(lw)  # normalised quadrature weights of p(alpha_j)
                Y = demos[i]
                T = Y.shape[0]
                Psi = basis(phase.z(g, T, dt))  # (G, T, N)
                items = []
                n_i = 0
                for f in fr_of[i]:
                    m = max(1, int(round(f * T)))
                    # targets: every observed entry of the target DoFs that is not evidence (rows >= m
                    # of the observed DoFs, all rows of the others), scored on at most MAX_ROWS evenly
                    # spaced rows
                    tgt = ~np.isnan(Y[:, list(tdims)])
                    tgt[:m, obs_cols] = False
                    rows = np.flatnonzero(tgt.any(axis=1))
                    if rows.size > MAX_ROWS:
                        rows = rows[np.unique(np.round(np.linspace(0, rows.size - 1, MAX_ROWS)).astype(int))]
                    if rows.size == 0 or (evidence == "complete" and np.isnan(Y[:m, list(dims)]).any()):
                        continue  # (before the statistics: a skipped prefix needs none)
                    st = stats_grid(Psi[:, :m], Y[:m, list(dims)])
                    items.append((st, Psi[:, rows], np.where(tgt[rows], Y[rows][:, list(tdims)], 0.0), tgt[rows],
                                  m, rows, {}))
                    n_i += int(tgt[rows].sum())
                extra = (a_mean, a_var, g[:, 0], Y)
                if setup is not None:
                    setup[skey] = (lw, items, extra, n_i)
            if evidence == "complete" and not items:
                continue  # no prefix of this held-out demo has complete evidence
            n_pred += n_i
            if fold_moments is None:
                mu_i = mus[rest].mean(axis=0)
                E = mus[rest] - mu_i
                S_i = symmetrize((E.T @ E + sumC - covs[i]) / (K - 1))
                tv_i = target_var
            else:
                mu_i, S_i, *tv = fold_moments(int(i), rest)
                tv_i = tv[0] if tv else target_var
            data.append((mu_i, (S_i, tv_i), lw, items, extra))
        if not data:
            raise NoCompletePrefixError("no held-out prefix has complete evidence (every held-out demo has a "
                                        f"missing entry before each of its observed fractions {fractions!r})")
        self.data = data
        self.n_pred = n_pred
        self._prior_cache: dict = {}
        # every held-out prefix (fold, item) in one flat list: their posteriors are factorised in batches
        self._flat = flat = [(f_i, j) for f_i, d in enumerate(data) for j in range(len(d[3]))]
        self._flat_fold = np.array([f_i for f_i, _ in flat], dtype=int)
        self._base = base = [prior_terms(data[f_i][3][j][0], data[f_i][0][oi]) for f_i, j in flat]
        # A, b - A m, r, n
        self._base_stack = tuple(np.stack([b[k] for b in base]) for k in range(4)) if base else None
        self._refined: list = [{} for _ in flat]  # per prefix: path -> prior_terms of that refined grid
        self.n_evals = 0
        self._predicted: set = set()  # candidates (kappa, noise) predicted so far
        self._pred_cache: dict = {}
        self._work: dict = {}  # scratch arrays of the batched factorisations, kept across evaluations

    def priors(self, kappa):
        """Per held-out demo under Sigma(kappa): the observed block's precision Lam_o and its
        covariance's log-determinant, the regression J of the targets' weights on the observed ones,
        the targets' conditional covariance blocks Sc (nT, N, N), Lam_o mu_o and mu_t - J mu_o."""
        prior_cache = self._prior_cache
        if kappa not in prior_cache:
            N, oi, ti = self.N, self.oi, self.ti
            out = []
            for mu_i, (S_i, tv_i), *_ in self.data:
                Sig = shrunk(S_i, tv_i, self.K - 1, kappa)
                Sig_o = Sig[oi]  # the observed rows (oN, D N)
                Lo = chol(Sig_o[:, oi], what="leave-one-out Sigma_w (observed block)")
                Lam_o = inv_from_chol(Lo)
                J = Sig_o[:, ti].T @ Lam_o  # w_t = mu_t + J (w_o - mu_o) + eps (Gaussian conditioning)
                # the diagonal blocks of the targets' conditional covariance Sig_tt - J Sig_ot
                blocks = np.stack([Sig[d * N:(d + 1) * N, d * N:(d + 1) * N]
                                   - J[j * N:(j + 1) * N] @ Sig_o[:, d * N:(d + 1) * N]
                                   for j, d in enumerate(self.tdims)])
                out.append((Lam_o, float(logdet_from_chol(Lo)), J, symmetrize(blocks), Lam_o @ mu_i[oi],
                            mu_i[ti] - J @ mu_i[oi]))
            Lams = np.stack([x[0] for x in out])
            lds = np.array([x[1] for x in out])
            prior_cache.clear()  # one kappa at a time in the searches: keep memory flat
            prior_cache[kappa] = (out, Lams, lds)
        return prior_cache[kappa]

    def predictions(self, no, kappa, need_var=True):
        """Per held-out demo and prefix: squared errors e2 and predicted variances A without the
        target DoFs' noise, (R, nT) each, under the observed DoFs' noise ``no`` and ``kappa``
        (eq. 19-26). Phase grid points outside 1 - PRUNE of the posterior mass are dropped.
        ``need_var=False``: the predicted mean alone (A is None), for a score of the mean: most of
        a prediction's cost is its variance. ``n_evals`` counts the candidates predicted (one whose
        mean was predicted and then its variance counts once)."""
        cand = (float(kappa), no.tobytes())
        key = cand + (bool(need_var),)
        if key in self._pred_cache:
            return self._pred_cache[key]
        if cand not in self._predicted:
            self._predicted.add(cand)
            self.n_evals += 1
        data, flat, base = self.data, self._flat, self._base
        N, nT, n_grid, grid_rounds = self.N, self.nT, self.n_grid, self.grid_rounds
        pri, Lams, lds = self.priors(kappa)
        # round 0 of every prefix on its base grid in one batch, then the prefixes whose posterior
        # is not resolved again on a finer grid, in one batch per round
        state = [None] * len(flat)  # (keep, w, L^T at keep, terms, Pr) of the final round
        active = list(range(len(flat)))
        grids = [(data[f_i][4][2], data[f_i][2], (), data[f_i][3][j][0], data[f_i][3][j][1], base[q])
                 for q, (f_i, j) in enumerate(flat)]
        for rnd in range(grid_rounds + 1):
            if not active:
                break
            if rnd == 0:
                A_, bm_, r_, n_ = self._base_stack
            else:
                A_, bm_, r_, n_ = (np.stack([grids[q][5][k] for q in active]) for k in range(4))
            fa = self._flat_fold[active]
            kept = {}

            def select(row, ll_row):
                """The prefix's posterior weights and kept grid points (eq. 19); the factors at
                those points if this is its final round."""
                lw = grids[active[row]][1]
                lwp = ll_row + lw
                w = np.exp(lwp - lse(lwp))  # eq. (19)
                order = np.argsort(-w, kind="stable")
                keep = order[:int(np.searchsorted(np.cumsum(w[order]), 1.0 - PRUNE)) + 1]
                kept[row] = (w, keep)
                return keep if rnd == grid_rounds or keep.size >= 3 else None

            _, L = posteriors(Lams[fa], lds[fa], A_, bm_, r_, n_, no, self._work, select=select)
            nxt = []
            for row, q in enumerate(active):
                f_i, j = flat[q]
                grid, lw, path, st, Pr, terms = grids[q]
                w, keep = kept[row]
                if L[row] is not None:  # the final round of this prefix
                    state[q] = (keep, w, L[row], terms, Pr)
                    continue
                # the posterior is not resolved: integrate again, finer. The new grid depends
                # only on the kept points' index range, so its statistics are cached by that path
                a_mean, a_var, _, Y = data[f_i][4]
                m, rows, rcache = data[f_i][3][j][4], data[f_i][3][j][5], data[f_i][3][j][6]
                path = path + ((int(keep.min()), int(keep.max())),)
                entry = rcache.get(path)
                if entry is None:
                    h = grid[1] - grid[0]
                    lo = max(float(grid[keep].min() - h), self.a_min)
                    hi = max(float(grid[keep].max() + h), lo * (1 + 1e-9))
                    gr = np.linspace(lo, hi, n_grid)
                    lwr = -0.5 * (gr - a_mean) ** 2 / a_var
                    z = self.phase.z(gr[:, None], Y.shape[0], self.dt)
                    entry = (gr, lwr - lse(lwr), stats_grid(self.basis(z[:, :m]), Y[:m, list(self.dims)]),
                             self.basis(z[:, rows]))
                    if REFINE_CACHE > 0:
                        while len(rcache) >= REFINE_CACHE:
                            rcache.pop(next(iter(rcache)))
                        rcache[path] = entry
                rc = self._refined[q]
                terms = rc.get(path)
                if terms is None:
                    terms = prior_terms(entry[2], data[f_i][0][self.oi])
                    while REFINE_CACHE > 0 and len(rc) >= REFINE_CACHE:
                        rc.pop(next(iter(rc)))
                    rc[path] = terms
                grids[q] = (entry[0], entry[1], path, entry[2], entry[3], terms)
                nxt.append(q)
            active = nxt
        out = [[] for _ in data]
        for q, (f_i, j) in enumerate(flat):
            keep, w, L, terms, P = state[q]
            _, J, Sc, h0, mt = pri[f_i][1:]
            Yr, tg = data[f_i][3][j][2], data[f_i][3][j][3]
            wk = w[keep] / w[keep].sum()
            P = P[keep]  # (g, R, N)
            g = keep.size
            if not need_var:  # the mean alone: J m by triangular solves (`heldout.kept_mean`)
                mw = (mt + kept_mean(L, keep, h0, terms[4], no, J)).reshape(g, nT, N)
                mean = np.einsum("g,grd->rd", wk, np.matmul(P, np.swapaxes(mw, 1, 2)))  # eq. (25), (23)
                out[f_i].append(((Yr - mean) ** 2, None, tg))
                continue
            # J m and J C J^T at the kept grid points, with m the posterior mean of the weights (eq.
            # 13) and C = P^-1 their posterior covariance (eq. 12), P = L L^T: with Z = L^-1 J^T,
            # J m = J P^-1 h = Z^T L^-1 h and J C J^T = Z^T Z
            Jm, Z = kept_moments(L, keep, h0, terms[4], no, J)  # L: the factors' transposes at keep
            mw = (mt + Jm).reshape(g, nT, N)  # conditional mean of the targets' weights
            means = np.matmul(P, np.swapaxes(mw, 1, 2))  # (g, R, nT), eq. (25)
            Zd = Z.reshape(g, nT, N, -1)  # (g, nT, N, oN): the rows of Z^T per target DoF
            Cd = np.matmul(Zd, np.swapaxes(Zd, 2, 3)) + Sc  # J C J^T per target DoF (g, nT, N, N)
            var0 = np.einsum("grn,gdrn->grd", P, np.matmul(P[:, None], Cd))  # eq. (26)
            mean = np.einsum("g,grd->rd", wk, means)  # eq. (23)
            A = np.einsum("g,grd->rd", wk, np.maximum(var0, 0.0) + (means - mean) ** 2)  # eq. (24)
            out[f_i].append(((Yr - mean) ** 2, A, tg))
        if len(self._pred_cache) >= PRED_CACHE:
            self._pred_cache.pop(next(iter(self._pred_cache)))
        self._pred_cache[key] = out
        return out

    def per_fold(self, pred, nt):
        """Gaussian log score of the held-out entries per held-out demo, target noise nt (nT,)."""
        tot = np.zeros(len(self.data))
        for f_i, res in enumerate(pred):
            for e2, A, tg in res:
                v = A + nt
                tot[f_i] += float(np.sum(np.where(tg, -0.5 * (LOG2PI + np.log(v) + e2 / v), 0.0)))
        return tot / max(self.n_pred, 1) * len(self.data)  # mean over folds = the score per predicted value

    def per_fold_mean(self, pred):
        """The ``criterion="mean"`` score per held-out demo (`heldout.prefix_log_mse`)."""
        return prefix_log_mse(pred, self.v_t, self.n_pred)

    def profile(self, pred):
        """log10 s_d of each never-observed target DoF, on its own entries: the best of
        PROFILE_DECADES by the log score; under ``criterion="mean"`` the smallest whose +-2 sd band
        holds at least BAND_COVERAGE of them (the calibration's criterion, not a stage's)."""
        out = {}
        v = self.v
        flat_pred = [x for res in pred for x in res]
        for d, j in zip(self.prof, self.prof_col):
            nc = v[d] * 10.0 ** PROFILE_DECADES
            # the DoF's scored entries of every held-out prefix, in one array
            a = np.concatenate([A[:, j][tg[:, j]] for _, A, tg in flat_pred])
            e = np.concatenate([e2[:, j][tg[:, j]] for e2, _, tg in flat_pred])
            vv = a[None, :] + nc[:, None]
            if self.criterion == "mean":
                held = np.mean(e[None, :] <= 4.0 * vv, axis=1)  # rises with the noise
                ok = np.flatnonzero(held >= BAND_COVERAGE)
                out[d] = float(PROFILE_DECADES[int(ok[0]) if ok.size else -1])
                continue
            tot = -0.5 * np.sum(np.log(vv) + e[None, :] / vv, axis=1)
            out[d] = float(PROFILE_DECADES[int(np.argmax(tot))])
        return out

    def coverage(self, pred, nt, scale=1.0):
        """Share of the held-out target entries inside the predicted +-2 sd band, target noise nt,
        predicted variance times ``scale`` (nT,)."""
        inside = sum(float(np.sum((e2 <= 4.0 * scale * (A + nt)) & tg)) for res in pred for e2, A, tg in res)
        return inside / max(self.n_pred, 1)

    def score(self, noise, kappa, crit):
        """Per held-out demo, the criterion ``crit`` ("log": the Gaussian log score of the held-out
        entries under the predictions, eq. 19-26; "mean": `prefix_log_mse`) under the noise (D,)
        and ``kappa``, and the noise with the never-observed target DoFs' profiled in (under
        "mean", which predicts the mean alone, the noise as given: `with_profile` adds it)."""
        no = np.ascontiguousarray(noise[list(self.dims)])
        if crit == "mean":
            return self.per_fold_mean(self.predictions(no, kappa, need_var=False)), noise.copy()
        pred = self.predictions(no, kappa)
        noise = self.with_profile(noise, pred)
        return self.per_fold(pred, noise[list(self.tdims)]), noise

    def with_profile(self, noise, pred):
        """The noise (D,) with the never-observed target DoFs' profiled in from the full
        predictions ``pred`` of that noise (`profile`), as `score` gives it under "log"."""
        noise = noise.copy()
        for d, ls in self.profile(pred).items():
            noise[d] = self.v[d] * 10.0 ** ls
        return noise
