"""Sec. IV-B: training letters with a random run of rows removed; a ProMP trained by EM (eq. 7-10)
against one trained by linear regression (Fig. 8, 9, 10)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError
from handover_sim.experiments.letters.common import (
    ALL_PERCENTS, RMS_DEFINITION, SCHEMA_VERSION, check_common, check_subset, jsonable, mean_std,
    progress_bar, seeds, stats_at, write_json)
from handover_sim.experiments.letters.data import LetterDataConfig, make_letters, remove_random_run
from handover_sim.experiments.letters.evaluate import model_summary, rms_error, sweep

__all__ = ["MissingDataConfig", "run_missing_data"]


@dataclass(frozen=True)
class MissingDataConfig:
    """Sec. IV-B: training trajectories with a random run of ``n_missing`` steps removed; a ProMP
    trained by EM (eq. 7-10) versus one trained by linear regression (ridge least squares per demo).

    Attributes
    ----------
    data : the letter data set (the same distribution as IV-A.1).
    n_missing : length of the removed run, steps (the paper: 180).
    n_basis, n_samples, percents, summary_percents : as in :class:`PhaseEstimationConfig`.
    em_max_iter : EM iterations at most.
    example_train : which training trajectory (index into the training set) Fig. 9 shows.
    n_shown : how many gapped training trajectories Fig. 8 shows (the paper: 3).
    """

    data: LetterDataConfig = field(default_factory=LetterDataConfig)
    n_missing: int = 180
    n_basis: int = 20
    n_samples: int = 50
    percents: tuple[float, ...] = ALL_PERCENTS
    summary_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    em_max_iter: int = 100
    example_train: int = 0
    n_shown: int = 3

    def __post_init__(self) -> None:
        check_common(self)
        check_subset(self, "summary_percents")
        if not 1 <= self.n_missing <= self.data.min_steps - 2:
            raise InvalidInputError(
                f"n_missing must be in [1, min_steps - 2] = [1, {self.data.min_steps - 2}], "
                f"got {self.n_missing}")
        if self.em_max_iter < 1:
            raise InvalidInputError(f"em_max_iter must be >= 1, got {self.em_max_iter}")


def _approximation(model: Any, gapped: np.ndarray, alpha: float, dt: float) -> np.ndarray:
    """(T, 2) EM approximation of a gapped training trajectory (Fig. 9(b)).

    The posterior mean of the weights given the observed rows and the demo's own phase parameter
    (``predict(..., alpha=alpha)``) mapped back to the trajectory: for the EM model this is the E-step
    of eq. (8) at convergence.
    """
    T = len(gapped)
    pr = model.predict(gapped, dt, alpha=alpha, horizon=T)
    return np.asarray(pr.mean, float)[:T].copy()


def _regression_approximation(model: Any, gapped: np.ndarray, alpha: float, dt: float) -> np.ndarray:
    """(T, 2) linear-regression approximation of a gapped training trajectory (Fig. 9(a)).

    Eq. (3) solved for this demo alone, per DoF on its observed rows, by the core's own ridge
    least squares (:func:`handover_sim.promp.learn.fit_lstsq`, ``lam = ridge * tr(Psi^T Psi) / N``)
    with the model's basis and ridge: the per-demo weights the "lstsq" fit builds its Gaussian from
    (the model does not store them), mapped back to the trajectory.
    """
    from handover_sim.promp import GaussianBasis
    from handover_sim.promp.learn import demo_stats, fit_lstsq

    T, D = gapped.shape
    N = model.n_basis
    basis = GaussianBasis(N, width=model.basis_width)
    Psi = basis(np.clip(alpha * np.arange(T) * dt, 0.0, 1.0))  # eq. (4), z = alpha t (eq. 1)
    w = fit_lstsq([demo_stats(Psi, gapped)], ridge=model.ridge)[0]  # (D N,), DoF blocks
    return np.stack([Psi @ w[d * N:(d + 1) * N] for d in range(D)], axis=1)


def run_missing_data(config: MissingDataConfig | None = None, out_dir: str | os.PathLike | None = None,
                     *, rng: int | np.random.Generator | None = 0, progress: bool = True
                     ) -> dict[str, Any]:
    """Sec. IV-B: remove a random run of 180 steps from every training letter; train by EM and by
    linear regression; compare their predictions of the (complete) test letters.

    Parameters
    ----------
    config : the experiment; default :class:`MissingDataConfig()`.
    out_dir : folder for ``missing_data.json`` and ``fig8_gapped_training.png``,
        ``fig9_approximation.png``, ``fig10_rms_em_vs_lstsq.png``; None writes nothing.
    rng : int seed or Generator (data, gaps, fits, phase samples).
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``,
    ``rms_definition``, ``gaps`` (start row, length, fraction missing per training trajectory),
    ``percents``, and per method m in {"em", "lstsq"}: ``rms[m]`` (n_test, P), ``rms_mean[m]``,
    ``rms_std[m]`` (P,), ``rms_unobserved[m]``; ``gap_reconstruction_rms[m]`` (n_train,) RMS of the
    approximation (Fig. 9) over the removed rows against the truth; ``em_better_fraction`` (P,) share of
    tests where EM's RMS is below regression's; ``refused`` {m: int} (see :func:`run_phase_estimation`);
    ``model``; ``summary``; ``figures``; ``wall_time_s``.
    """
    # The core (and with it scipy) is imported when a study runs, not when the package is imported.
    from handover_sim.promp import ProMP

    cfg = config or MissingDataConfig()
    t0 = time.perf_counter()
    s_data, s_gap, s_em, s_ls, s_pred = seeds(rng, 5)
    data = make_letters(cfg.data, rng=s_data)
    g = np.random.default_rng(s_gap)
    train_true = [data.truth[i] for i in data.train_idx]
    gapped, starts = [], []
    for y in data.train():
        yg, st = remove_random_run(y, cfg.n_missing, rng=g)
        gapped.append(yg)
        starts.append(st)
    frac = np.array([cfg.n_missing / len(y) for y in gapped])
    models = {
        "em": ProMP(2, n_basis=cfg.n_basis).fit(gapped, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_em),
        "lstsq": ProMP(2, n_basis=cfg.n_basis).fit(gapped, data.dt, method="lstsq", rng=s_ls),
    }
    a_train = data.alphas[data.train_idx, 0]
    approx = {
        "em": [_approximation(models["em"], y, a, data.dt) for y, a in zip(gapped, a_train)],
        "lstsq": [_regression_approximation(models["lstsq"], y, a, data.dt) for y, a in zip(gapped, a_train)],
    }
    gap_rms = {m: np.array([rms_error(ap[i], train_true[i], slice(starts[i], starts[i] + cfg.n_missing))
                            for i in range(len(gapped))]) for m, ap in approx.items()}
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    P, n_test = len(cfg.percents), len(test_obs)
    rms = {m: np.empty((n_test, P)) for m in models}
    rms_u = {m: np.empty((n_test, P)) for m in models}
    refused = {m: 0 for m in models}
    with progress_bar(n_test * len(models), "IV-B missing data (EM vs lstsq)", progress) as bar:
        for m, mod in models.items():
            for j in range(n_test):
                sw = sweep(mod, test_obs[j], test_true[j], data.dt, cfg.percents,
                           n_samples=cfg.n_samples, seed=s_pred)
                refused[m] += sw.refused
                rms[m][j], rms_u[m][j] = sw.rms, sw.rms_unobserved
                bar.update(1)
    stats = {m: mean_std(rms[m]) for m in models}
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.missing_data/{SCHEMA_VERSION}",
        "experiment": "IV-B missing data: EM versus linear regression",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "rms_definition": RMS_DEFINITION,
        "gaps": {"start": starts, "length": cfg.n_missing, "fraction_missing": frac,
                 "fraction_min": float(frac.min()), "fraction_max": float(frac.max())},
        "percents": list(cfg.percents),
        "rms": rms, "rms_unobserved": rms_u,
        "rms_mean": {m: s[0] for m, s in stats.items()}, "rms_std": {m: s[1] for m, s in stats.items()},
        "em_better_fraction": (rms["em"] < rms["lstsq"]).mean(axis=0),
        "refused": refused,
        "gap_reconstruction_rms": gap_rms,
        "model": {m: model_summary(mod) for m, mod in models.items()},
        "summary": {
            "rms": {m: stats_at(cfg.percents, rms[m], cfg.summary_percents) for m in models},
            "gap_reconstruction_rms": {m: {"mean": float(v.mean()), "std": float(v.std())}
                                       for m, v in gap_rms.items()},
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        k = min(cfg.n_shown, len(gapped))
        figs.append(str(plots.plot_gapped_training(out / "fig8_gapped_training.png", gapped[:k],
                                                   train_true[:k], data.dt)))
        i = cfg.example_train
        figs.append(str(plots.plot_approximations(
            out / "fig9_approximation.png", gapped[i], train_true[i],
            {"(a) linear regression": approx["lstsq"][i], "(b) EM": approx["em"][i]}, data.dt)))
        figs.append(str(plots.plot_rms_curves(
            out / "fig10_rms_em_vs_lstsq.png", cfg.percents,
            {"trained by EM": tuple(map(np.array, stats["em"])),
             "trained by linear regression": tuple(map(np.array, stats["lstsq"]))},
            title=f"Training data with {cfg.n_missing}-step gaps: RMS over {n_test} tests (Fig. 10)")))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        write_json(Path(out_dir) / "missing_data.json", res)
    return jsonable(res)

