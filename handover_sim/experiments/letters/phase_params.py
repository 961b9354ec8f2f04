"""Sec. IV-C: one phase parameter (eq. 1) against two (eq. 11) on letters that change speed within
the movement (Fig. 11)."""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments.letters.common import (
    RMS_DEFINITION, SCHEMA_VERSION, check_percents, jsonable, mean_std, n_rows, progress_bar, seeds,
    write_json)
from handover_sim.experiments.letters.data import TwoPhaseDataConfig, make_two_phase_letters
from handover_sim.experiments.letters.evaluate import model_summary, prediction_band, sweep

__all__ = ["PhaseParamsConfig", "run_phase_params"]


@dataclass(frozen=True)
class PhaseParamsConfig:
    """Sec. IV-C: one versus two phase parameters on letters that change speed within the movement.

    Attributes
    ----------
    data : the two-phase letter data set.
    n_basis, n_samples : as in :class:`PhaseEstimationConfig`.
    n_phase_params : phase parameters of the multi-parameter model (eq. 11; the paper: 2).
    t_max : time limit of the multi-parameter phase, s; None -> ``t_max_factor`` x the longest training
        movement (the same rule as LinearPhase's default limit, 2 x).
    t_max_factor : see ``t_max``.
    phase_basis : where the multi-parameter phase's time basis phi(t) (eq. 11) sits: "t_max"
        (centres evenly over [0, t_max], std = centre spacing: the core's default) or "durations"
        (centres evenly over [0, mean training duration], full width at half maximum = spacing;
        `MultiPhase.for_durations`).
    phase_width : std of the time basis in units of its span; None: the rule of ``phase_basis``.
    calibrate : `ProMP.fit`'s ``calibrate`` for both models (False: the paper's inference).
    observed_percent : observed part of every test trajectory (the paper's Fig. 11: 30 %).
    percents : further observed parts at which both models are evaluated (a curve; may be empty).
    em_max_iter : EM iterations at most, both models.
    em_phase_samples : phase samples alpha_j per iteration of the two-parameter EM (eq. 12-18; the
        core's ``n_phase_samples``). More samples than the core's default 20 make the sampled E-step's
        weights less noisy, so the EM is less likely to settle with a too narrow Sigma_alpha.
    em_alpha_init_spread : the core's ``alpha_init_spread`` for the two-parameter EM (initial
        Sigma_alpha = covariance of the demos' constant rates + (spread * mean rate)^2 I); None = the
        core's default (0.3). The constant-rate start has no spread in the slow-fast direction, which
        the sampling EM must then discover from its phase samples: a wider start puts samples there.
    example_test : which test trajectory Fig. 11 shows.
    """

    data: TwoPhaseDataConfig = field(default_factory=TwoPhaseDataConfig)
    n_basis: int = 20
    n_samples: int = 50
    n_phase_params: int = 2
    t_max: float | None = None
    t_max_factor: float = 2.0
    phase_basis: str = "t_max"
    phase_width: float | None = None
    calibrate: bool = True
    observed_percent: float = 30.0
    percents: tuple[float, ...] = (10, 20, 30, 40, 50, 60, 70, 80, 90)
    em_max_iter: int = 100
    em_phase_samples: int = 50
    em_alpha_init_spread: float | None = 1.0
    example_test: int = 0

    def __post_init__(self) -> None:
        if self.phase_basis not in ("t_max", "durations"):
            raise UnknownNameError("phase basis", self.phase_basis, ("t_max", "durations"))
        if self.phase_width is not None and not (self.phase_width > 0 and math.isfinite(self.phase_width)):
            raise InvalidInputError(f"phase_width must be None or a finite number > 0, got {self.phase_width}")
        if self.em_phase_samples < 1:
            raise InvalidInputError(f"em_phase_samples must be >= 1, got {self.em_phase_samples}")
        if self.em_alpha_init_spread is not None and not (
                self.em_alpha_init_spread >= 0 and math.isfinite(self.em_alpha_init_spread)):
            raise InvalidInputError(f"em_alpha_init_spread must be None or finite >= 0, got {self.em_alpha_init_spread}")
        if self.n_basis < 2 or self.n_samples < 1 or self.n_phase_params < 2:
            raise InvalidInputError(
                f"need n_basis >= 2, n_samples >= 1, n_phase_params >= 2, got {self.n_basis}, "
                f"{self.n_samples}, {self.n_phase_params}")
        if self.t_max is not None and not (self.t_max > 0 and math.isfinite(self.t_max)):
            raise InvalidInputError(f"t_max must be None or > 0 s, got {self.t_max}")
        if not (self.t_max_factor >= 1 and math.isfinite(self.t_max_factor)):
            raise InvalidInputError(f"t_max_factor must be finite and >= 1, got {self.t_max_factor}")
        check_percents("observed_percent", (self.observed_percent,))
        if self.percents:
            check_percents("percents", self.percents)
        n_test = self.data.letters.n_trajectories - self.data.letters.n_train
        if not 0 <= self.example_test < n_test:
            raise InvalidInputError(f"example_test must be in [0, {n_test}), got {self.example_test}")
        if self.em_max_iter < 1:
            raise InvalidInputError(f"em_max_iter must be >= 1, got {self.em_max_iter}")


def run_phase_params(config: PhaseParamsConfig | None = None, out_dir: str | os.PathLike | None = None,
                     *, rng: int | np.random.Generator | None = 0, progress: bool = True
                     ) -> dict[str, Any]:
    """Sec. IV-C: on letters that start slow and end fast (or the reverse), compare a ProMP with one
    phase parameter (eq. 1, EM of eq. 7-10) with one with two (eq. 11, EM of eq. 12-18).

    Parameters
    ----------
    config : the experiment; default :class:`PhaseParamsConfig()`.
    out_dir : folder for ``phase_params.json``, ``fig11_one_vs_two.png``, ``fig_two_phase_letters.png``
        and ``fig_rms_one_vs_two.png``; None writes nothing.
    rng : int seed or Generator (data, fits, phase samples).
    progress : show a tqdm progress bar.

    Returns
    -------
    dict, the JSON's content. Keys: ``schema``, ``experiment``, ``config``, ``data``, ``t_max``,
    ``rms_definition``, ``observed_percent``, ``rms_at_observed`` {"one", "two"} (n_test,),
    ``summary`` {"one": {mean, std}, "two": {mean, std}, "two_better_fraction"}, ``percents``,
    ``rms_mean``/``rms_std`` {"one", "two"} (P,), ``rms`` {"one", "two"} (n_test, P),
    ``rms_unobserved_at_observed``, ``refused`` {"one", "two"}, ``model``, ``figures``, ``wall_time_s``.
    """
    # The core (and with it scipy) is imported when a study runs, not when the package is imported.
    from handover_sim.promp import MultiPhase, ProMP

    cfg = config or PhaseParamsConfig()
    t0 = time.perf_counter()
    s_data, s_one, s_two, s_pred = seeds(rng, 4)
    data = make_two_phase_letters(cfg.data, rng=s_data)
    train = data.train()
    longest = max(len(y) for y in train) * data.dt
    t_max = cfg.t_max if cfg.t_max is not None else cfg.t_max_factor * longest
    with progress_bar(2, "IV-C fitting one- and two-parameter models", progress) as bar:
        one = ProMP(2, n_basis=cfg.n_basis).fit(train, data.dt, method="em", max_iter=cfg.em_max_iter,
                                                rng=s_one, calibrate=cfg.calibrate)
        bar.update(1)
        opts = {} if cfg.em_alpha_init_spread is None else {"alpha_init_spread": cfg.em_alpha_init_spread}
        if cfg.phase_basis == "durations":
            phase = MultiPhase.for_durations(cfg.n_phase_params, [(len(y) - 1) * data.dt for y in train],
                                             t_max=t_max, width=cfg.phase_width)
        else:
            phase = MultiPhase(cfg.n_phase_params, t_max, width=cfg.phase_width)
        two = ProMP(2, n_basis=cfg.n_basis, phase=phase,
                    n_phase_samples=cfg.em_phase_samples, **opts).fit(
            train, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_two, calibrate=cfg.calibrate)
        bar.update(1)
    models = {"one": one, "two": two}
    percents = sorted(set(cfg.percents) | {cfg.observed_percent})
    i_obs = percents.index(cfg.observed_percent)
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    n_test = len(test_obs)
    rms = {m: np.empty((n_test, len(percents))) for m in models}
    rms_u = {m: np.empty((n_test, len(percents))) for m in models}
    kept: dict[str, Any] = {}
    refused = {m: 0 for m in models}
    with progress_bar(n_test * 2, "IV-C one vs two phase parameters", progress) as bar:
        for m, mod in models.items():
            for j in range(n_test):
                sw = sweep(mod, test_obs[j], test_true[j], data.dt, percents, n_samples=cfg.n_samples,
                           seed=s_pred, keep=(cfg.observed_percent,) if j == cfg.example_test else ())
                refused[m] += sw.refused
                rms[m][j], rms_u[m][j] = sw.rms, sw.rms_unobserved
                if j == cfg.example_test:
                    kept[m] = sw.kept[cfg.observed_percent]
                bar.update(1)
    at = {m: rms[m][:, i_obs] for m in models}
    stats = {m: mean_std(rms[m]) for m in models}
    res: dict[str, Any] = {
        "schema": f"handover_sim.letters.phase_params/{SCHEMA_VERSION}",
        "experiment": "IV-C one versus two phase parameters",
        "config": cfg,
        "seed": rng if isinstance(rng, (int, np.integer)) else None,
        "data": data.summary(),
        "t_max": t_max,
        "rms_definition": RMS_DEFINITION,
        "observed_percent": cfg.observed_percent,
        "rms_at_observed": at,
        "rms_unobserved_at_observed": {m: rms_u[m][:, i_obs] for m in models},
        "percents": percents,
        "rms": rms, "rms_mean": {m: s[0] for m, s in stats.items()}, "rms_std": {m: s[1] for m, s in stats.items()},
        "refused": refused,
        "model": {m: model_summary(mod) for m, mod in models.items()},
        "summary": {
            **{m: {"mean": float(np.nanmean(v)), "std": float(np.nanstd(v))} for m, v in at.items()},
            "two_better_fraction": float((at["two"] < at["one"]).mean()),
            "paper_golf_cm": {"two": {"mean": 18.93, "std": 8.23}, "one": {"mean": 24.69, "std": 13.52}},
        },
    }
    figs: list[str] = []
    if out_dir is not None:
        from handover_sim.experiments import plots

        out = Path(out_dir)
        figs.append(str(plots.plot_letter_dataset(out / "fig_two_phase_letters.png", data.trajectories,
                                                  data.dt, title='Two-phase letters "a" (Sec. IV-C)')))
        T_ex = len(test_true[cfg.example_test])
        figs.append(str(plots.plot_phase_model_comparison(
            out / "fig11_one_vs_two.png", test_true[cfg.example_test], n_rows(cfg.observed_percent, T_ex),
            {"two phase parameters": prediction_band(kept["two"], T_ex),
             "one phase parameter": prediction_band(kept["one"], T_ex)}, data.dt, train=train,
            title=f"Prediction (mean +- 2 sigma) after observing {cfg.observed_percent:g}% (Fig. 11)")))
        figs.append(str(plots.plot_rms_curves(
            out / "fig_rms_one_vs_two.png", percents,
            {"two phase parameters": tuple(map(np.array, stats["two"])),
             "one phase parameter": tuple(map(np.array, stats["one"]))},
            title=f"Two-phase letters: RMS over {n_test} tests", colors=("red", "green"))))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        write_json(Path(out_dir) / "phase_params.json", res)
    return jsonable(res)

