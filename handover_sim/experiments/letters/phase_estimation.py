"""Sec. IV-A.1: online phase estimation and prediction on letters with one phase parameter
(Fig. 2, 3, 4, 5)."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim.errors import UnknownNameError
from handover_sim.experiments.letters.common import (
    ALL_PERCENTS, RMS_DEFINITION, SCHEMA_VERSION, check_common, check_subset, jsonable, mean_std, n_rows,
    progress_bar, seeds, stats_at, write_json)
from handover_sim.experiments.letters.data import LetterDataConfig, make_letters
from handover_sim.experiments.letters.evaluate import model_summary, prediction_band, sweep

__all__ = ["PhaseEstimationConfig", "run_phase_estimation"]


@dataclass(frozen=True)
class PhaseEstimationConfig:
    """Sec. IV-A.1: online phase estimation and prediction on letters with one phase parameter.

    Attributes
    ----------
    data : the letter data set.
    n_basis : learner basis functions per coordinate.
    method : how the ProMP is trained, "lstsq" (the paper: linear regression + eq. 1) or "em".
    n_samples : phase samples alpha_j drawn from p(alpha) (the paper: 50). The same S samples are used
        for every test trajectory (one draw, as in the paper).
    percents : observed parts at which the test trajectory is predicted (the paper: 1, 2, ..., 100 %).
    posterior_percents : observed parts shown in Fig. 3 and used for the entropy summary.
    prediction_percents : observed parts shown in Fig. 4.
    summary_percents : observed parts whose RMS is listed in ``summary`` of the JSON.
    example_test : which test trajectory (index into the test set) Fig. 3 and 4 show.
    calibrate_search : the calibration's search of the fit (`ProMP.fit`'s ``calibrate_search``):
        "sweep" (the default, every decade) or "climb" (cheaper; see the README's "A cheaper search").
    """

    data: LetterDataConfig = field(default_factory=LetterDataConfig)
    n_basis: int = 20
    method: str = "lstsq"
    n_samples: int = 50
    percents: tuple[float, ...] = ALL_PERCENTS
    posterior_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    prediction_percents: tuple[float, ...] = (5, 40)
    summary_percents: tuple[float, ...] = (5, 10, 20, 40, 60)
    example_test: int = 0
    calibrate_search: str = "sweep"

    def __post_init__(self) -> None:
        check_common(self)
        if self.method not in ("lstsq", "em"):
            raise UnknownNameError("training method", self.method, ("lstsq", "em"))
        if self.calibrate_search not in ("sweep", "climb"):
            raise UnknownNameError("calibration search", self.calibrate_search, ("sweep", "climb"))
        for name in ("posterior_percents", "prediction_percents", "summary_percents"):
            check_subset(self, name)


def run_phase_estimation(config: PhaseEstimationConfig | None = None, out_dir: str | os.PathLike | None = None,
                         *, rng: int | np.random.Generator | None = 0, progress: bool = True
                         ) -> dict[str, Any]:
    """Sec. IV-A.1: train on 20 letters (least squares + eq. 1), predict 20 test letters online.

    For every test trajectory the model observes 1 %, 2 %, ... of it (``config.percents``) and predicts
    the whole trajectory (eq. 19-26) with S phase samples drawn once from p(alpha).

    Parameters
    ----------
    config : the experiment; default :class:`PhaseEstimationConfig()`.
    out_dir : folder for ``phase_estimation.json`` and the figures ``fig2_letters.png``,
        ``fig3_phase_posterior.png``, ``fig4_predictions.png``, ``fig5_rms.png``; None writes nothing.
    rng : int seed or Generator; seeds the data, the fit and the phase samples.
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``,
    ``rms_definition``, ``percents`` (P,), ``rms`` (n_test, P), ``rms_unobserved`` (n_test, P),
    ``rms_mean``/``rms_std`` (P,), ``entropy`` (n_test, P) nats, ``entropy_mean`` (P,),
    ``alpha_mean`` (n_test, P) posterior-mean alpha 1/s, ``alpha_true`` (n_test,),
    ``alpha_rel_error_mean`` (P,), ``refused`` (number of (test, percent) predictions the model refused
    because the observation was longer than it allows; their entries are null), ``example`` (Fig. 3
    weights and samples), ``model``,
    ``summary`` ({"rms": {percent: {mean, std}}, "entropy": ...}), ``figures``, ``wall_time_s``.
    """
    # The core (and with it scipy) is imported when a study runs, not when the package is imported.
    from handover_sim.promp import ProMP

    cfg = config or PhaseEstimationConfig()
    t0 = time.perf_counter()
    s_data, s_fit, s_pred = seeds(rng, 3)
    data = make_letters(cfg.data, rng=s_data)
    model = ProMP(2, n_basis=cfg.n_basis)
    model.fit(data.train(), data.dt, method=cfg.method, rng=s_fit, calibrate_search=cfg.calibrate_search)
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    a_true = data.alphas[data.test_idx, 0]
    P, n_test = len(cfg.percents), len(test_obs)
    rms, rms_u, ent = np.empty((n_test, P)), np.empty((n_test, P)), np.empty((n_test, P))
    a_mean = np.empty((n_test, P))
    keep = set(cfg.posterior_percents) | set(cfg.prediction_percents)
    example: dict[str, Any] = {}
    refused = 0
    with progress_bar(n_test, "IV-A.1 phase estimation", progress) as bar:
        for j in range(n_test):
            sw = sweep(model, test_obs[j], test_true[j], data.dt, cfg.percents, n_samples=cfg.n_samples,
                       seed=s_pred, keep=keep if j == cfg.example_test else ())
            refused += sw.refused
            rms[j], rms_u[j], ent[j], a_mean[j] = sw.rms, sw.rms_unobserved, sw.entropy, sw.alpha_mean[:, 0]
            if j == cfg.example_test:
                example = {"kept": sw.kept}
            bar.update(1)
    kept = example.pop("kept")
    T_ex = len(test_true[cfg.example_test])
    any_pred = next(iter(kept.values()))
    example.update({
        "test_index": cfg.example_test,
        "alpha_true": float(a_true[cfg.example_test]),
        "alpha_samples": np.asarray(any_pred.phase_samples, float).ravel(),
        "posterior_weights": {f"{p:g}": np.asarray(kept[p].weights, float) for p in cfg.posterior_percents},
        "n_observed": {f"{p:g}": n_rows(p, T_ex) for p in cfg.prediction_percents},
    })
    rel = np.abs(a_mean - a_true[:, None]) / a_true[:, None]
    mu, sd = mean_std(rms)
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.phase_estimation/{SCHEMA_VERSION}",
        "experiment": "IV-A.1 online phase estimation and prediction",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "rms_definition": RMS_DEFINITION,
        "percents": list(cfg.percents),
        "rms": rms, "rms_unobserved": rms_u, "rms_mean": mu, "rms_std": sd,
        "entropy": ent, "entropy_mean": mean_std(ent)[0],
        "alpha_true": a_true, "alpha_mean": a_mean, "alpha_rel_error_mean": mean_std(rel)[0],
        "refused": refused,
        "example": example,
        "model": model_summary(model),
        "summary": {
            "rms": stats_at(cfg.percents, rms, cfg.summary_percents),
            "entropy": stats_at(cfg.percents, ent, cfg.posterior_percents),
            "alpha_rel_error": stats_at(cfg.percents, rel, cfg.posterior_percents),
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        figs.append(str(plots.plot_letter_dataset(out / "fig2_letters.png", data.trajectories, data.dt)))
        figs.append(str(plots.plot_phase_posterior(
            out / "fig3_phase_posterior.png", example["alpha_samples"],
            {p: kept[p].weights for p in cfg.posterior_percents}, example["alpha_true"])))
        figs.append(str(plots.plot_letter_predictions(
            out / "fig4_predictions.png", test_true[cfg.example_test], data.dt,
            {p: prediction_band(kept[p], T_ex) for p in cfg.prediction_percents},
            {p: n_rows(p, T_ex) for p in cfg.prediction_percents},
            title="Predictions after observing part of a test trajectory (Fig. 4)")))
        figs.append(str(plots.plot_rms_curves(
            out / "fig5_rms.png", cfg.percents, {f"ProMP ({cfg.method})": (np.array(mu), np.array(sd))},
            title=f"Observed part vs RMS error, mean +- std over {n_test} tests (Fig. 5)")))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        write_json(Path(out_dir) / "phase_estimation.json", res)
    return jsonable(res)


