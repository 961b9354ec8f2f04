"""Sec. IV-C, golf putting (Fig. 1(b), 12): one phase parameter (eq. 1) against two (eq. 11).

Protocol (the paper's): train both models by EM on whole strokes; observe every test stroke until
before its x DoF (the one with the largest range, along the target line) reaches its minimum, i.e.
during the backswing; predict the rest. Score each test stroke by the RMS error of the prediction
mean against the noise-free stroke over the predicted rows, in cm; mean and std over the test strokes;
repeat for several seeds (data, fits and phase samples all follow from the seed).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from handover_sim.errors import InvalidInputError, UnknownNameError
from handover_sim.experiments.golf.data import PuttingConfig, PuttingSet, make_putts, x_min_row
from handover_sim.experiments.letters.common import jsonable, progress_bar, seeds, write_json
from handover_sim.experiments.letters.evaluate import model_summary, prediction_band, rms_error
from handover_sim.promp import MultiPhase, ProMP

__all__ = ["GolfConfig", "observed_rows", "run_golf_seed", "run_golf", "quick_config", "format_golf",
           "SCHEMA_VERSION", "PAPER_CM", "RMS_DEFINITION", "PHASE_BASES", "PHASE_PROPOSALS", "multi_phase",
           "alignment"]

SCHEMA_VERSION = 2

PHASE_BASES = ("t_max", "durations")
PHASE_PROPOSALS = ("constrained", "posterior", "prior")

PAPER_CM = {"two": {"mean": 18.93, "std": 8.23}, "one": {"mean": 24.69, "std": 13.52}}

RMS_DEFINITION = (
    "rms = 100 * sqrt(mean_k ||mean_pred[k] - y_true[k]||^2) in cm: Euclidean 3-D error of the "
    "putter-head position, the prediction mean evaluated on the true time grid of the test stroke "
    "(horizon = its length T) against the noise-free stroke, over the predicted rows k = m..T-1, "
    "where rows 0..m-1 are observed and row m is the minimum of the recorded x (the top of the "
    "backswing). rms_whole: the same over all rows 0..T-1. Statistics over test strokes: mean and "
    "population std.")


@dataclass(frozen=True, kw_only=True)
class GolfConfig:
    """The golf-putting experiment.

    Attributes
    ----------
    data : the putting data set.
    seeds : the seeds of the repetitions (each seeds the data, both fits and the phase samples).
    n_basis : basis functions per DoF (the paper: 20).
    n_samples : phase samples alpha_j of the prediction (eq. 19; the paper: 50).
    n_phase_params : phase parameters of the multi-parameter model (eq. 11; the paper: 2).
    t_max_factor : the multi-parameter phase's time limit t_max, in units of the longest training
        stroke.
    phase_basis : where the multi-parameter phase's time basis phi(t) (eq. 11) sits, one of
        PHASE_BASES. "t_max": centres evenly over [0, t_max], std = centre spacing (the core's
        default; with t_max = 2 x the longest stroke both functions change little over one
        stroke). "durations": centres evenly over [0, mean training duration] and each
        Gaussian's full width at half maximum equal to the spacing
        (`MultiPhase.for_durations`), so the first function dominates the start of a stroke
        and the last its end.
    phase_width : std of the time basis in units of its span (t_max or the mean training
        duration); None: the rule of ``phase_basis``.
    em_max_iter : EM iterations at most, both models.
    em_phase_proposal : the core's ``phase_proposal`` of the two-parameter EM: "constrained" (the
        core's default, the EM of this round) or "posterior" (the EM before it) or "prior" (the
        paper's sampling).
    calibrate : `ProMP.fit`'s ``calibrate`` for both models (True: the core's default, the
        calibrated observation model of inference; False: the paper's inference).
    example_test : which test stroke (index into the test set) the Fig. 12 analog shows, first seed.
    """

    data: PuttingConfig = field(default_factory=PuttingConfig)
    seeds: tuple[int, ...] = (0, 1, 2, 3, 4)
    n_basis: int = 20
    n_samples: int = 50
    n_phase_params: int = 2
    t_max_factor: float = 2.0
    phase_basis: str = "t_max"
    phase_width: float | None = None
    em_max_iter: int = 100
    em_phase_proposal: str = "constrained"
    calibrate: bool = True
    example_test: int = 0

    def __post_init__(self) -> None:
        if self.em_phase_proposal not in PHASE_PROPOSALS:
            raise UnknownNameError("phase proposal", self.em_phase_proposal, PHASE_PROPOSALS)
        if not isinstance(self.calibrate, bool):
            raise InvalidInputError(f"calibrate must be True or False, got {self.calibrate!r}")
        if self.phase_basis not in PHASE_BASES:
            raise UnknownNameError("phase basis", self.phase_basis, PHASE_BASES)
        if self.phase_width is not None and (isinstance(self.phase_width, bool) or not (
                isinstance(self.phase_width, (int, float, np.floating)) and math.isfinite(self.phase_width)
                and self.phase_width > 0)):
            raise InvalidInputError(f"phase_width must be None or a finite number > 0 (units of the "
                                    f"basis span), got {self.phase_width!r}")
        if len(self.seeds) == 0 or not all(isinstance(s, (int, np.integer)) and s >= 0 for s in self.seeds):
            raise InvalidInputError(f"seeds must be a non-empty tuple of ints >= 0, got {self.seeds!r}")
        if self.n_basis < 2 or self.n_samples < 1 or self.n_phase_params < 2:
            raise InvalidInputError(
                f"need n_basis >= 2, n_samples >= 1, n_phase_params >= 2, got {self.n_basis}, "
                f"{self.n_samples}, {self.n_phase_params}")
        if not (self.t_max_factor >= 1 and math.isfinite(self.t_max_factor)):
            raise InvalidInputError(f"t_max_factor must be finite and >= 1, got {self.t_max_factor}")
        if self.em_max_iter < 1:
            raise InvalidInputError(f"em_max_iter must be >= 1, got {self.em_max_iter}")
        n_test = self.data.n_putters * self.data.strokes_per_putter - self.data.n_train
        if not 0 <= self.example_test < n_test:
            raise InvalidInputError(f"example_test must be in [0, {n_test}), got {self.example_test}")


def observed_rows(y: np.ndarray) -> int:
    """Rows observed under the paper's protocol: those before the minimum of x, ``argmin x`` of them.

    Parameters
    ----------
    y : (T, 3) recorded stroke.

    Returns
    -------
    m >= 1: rows 0..m-1 are observed; row m is the minimum of x (the top of the backswing).
    """
    m = x_min_row(y)
    if m < 1:
        raise InvalidInputError("the stroke's x has its minimum at row 0: no backswing to observe")
    return m


def _coverage(mean: np.ndarray, var: np.ndarray, strokes: Sequence[np.ndarray], dim: int) -> float:
    """Share of the rows of ``strokes`` whose DoF ``dim`` lies within mean +- 2 sd of a prediction."""
    sd = np.sqrt(np.maximum(var[:, dim], 0.0))
    inside = total = 0
    for y in strokes:
        n = min(len(y), len(mean))
        d = np.abs(y[:n, dim] - mean[:n, dim])
        inside += int(np.sum(d <= 2.0 * sd[:n]))
        total += n
    return inside / total if total else float("nan")


def multi_phase(cfg: GolfConfig, durations) -> MultiPhase:
    """The two-parameter model's phase (eq. 11) for training strokes of ``durations`` (K,) s,
    following ``cfg.phase_basis`` and ``cfg.phase_width``; t_max = ``cfg.t_max_factor`` x the longest."""
    d = np.asarray(durations, dtype=float)
    t_max = cfg.t_max_factor * float(d.max())
    if cfg.phase_basis == "durations":
        return MultiPhase.for_durations(cfg.n_phase_params, d, t_max=t_max, width=cfg.phase_width)
    return MultiPhase(cfg.n_phase_params, t_max, width=cfg.phase_width)


def alignment(model: ProMP, data: PuttingSet) -> dict[str, float]:
    """How well a fitted model's per-stroke phases line the training strokes up.

    Returns
    -------
    dict: ``z_top_sd`` and ``z_impact_sd``, the std over the training strokes of the phase z at the
    top of the backswing and at impact under each stroke's fitted alpha (0 = every stroke's top at
    the same phase); ``corr_alpha1_back_rate`` and ``corr_alpha2_down_rate`` (two parameters only),
    the correlation of the fitted alpha_1 with 1 / backswing time and of alpha_2 with 1 / downswing
    time over the training strokes.
    """
    tr = data.train_idx
    z_top, z_imp = [], []
    for a, i in zip(model.alphas_, tr):
        z = model.phase_.z(a, int(data.lengths[i]), data.dt)[0]
        z_top.append(z[data.top_row[i]])
        z_imp.append(z[data.impact_row[i]])
    out = {"z_top_sd": float(np.std(z_top)), "z_impact_sd": float(np.std(z_imp))}
    if model.alphas_.shape[1] >= 2:
        out["corr_alpha1_back_rate"] = float(np.corrcoef(model.alphas_[:, 0], 1.0 / data.back_time[tr])[0, 1])
        out["corr_alpha2_down_rate"] = float(np.corrcoef(model.alphas_[:, 1], 1.0 / data.down_time[tr])[0, 1])
    return out


def run_golf_seed(cfg: GolfConfig, seed: int, *, progress: bool = False, keep_example: bool = False
                  ) -> dict[str, Any]:
    """One repetition: data, both fits and the predictions of every test stroke for ``seed``.

    Returns
    -------
    dict with ``seed``, ``data`` (summary), ``t_max``, ``observed_rows`` (n_test,), per model
    m in {"one", "two"}: ``rms_cm[m]`` (n_test,) over the predicted rows, ``rms_whole_cm[m]``,
    ``coverage_train_x[m]`` (n_test,) share of the training strokes' x rows inside the prediction's
    +- 2 sd band, ``coverage_truth[m]`` (n_test,) share of the test stroke's predicted rows (all three
    DoFs) inside it, ``summary``, ``model``; with ``keep_example`` also ``example`` (arrays for the figure).
    """
    s_data, s_one, s_two, s_pred = seeds(int(seed), 4)
    data: PuttingSet = make_putts(cfg.data, rng=s_data)
    train = data.train()
    durations = np.array([(len(y) - 1) * data.dt for y in train])
    phase = multi_phase(cfg, durations)
    t_max = phase.t_max
    one = ProMP(3, n_basis=cfg.n_basis).fit(train, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_one,
                                            calibrate=cfg.calibrate)
    two = ProMP(3, n_basis=cfg.n_basis, phase=phase, phase_proposal=cfg.em_phase_proposal).fit(
        train, data.dt, method="em", max_iter=cfg.em_max_iter, rng=s_two, calibrate=cfg.calibrate)
    models = {"one": one, "two": two}
    test_obs, test_true = data.test(), [data.truth[i] for i in data.test_idx]
    n_test = len(test_obs)
    rows = np.array([observed_rows(y) for y in test_obs])
    rms = {m: np.empty(n_test) for m in models}
    rms_whole = {m: np.empty(n_test) for m in models}
    cov_train = {m: np.empty(n_test) for m in models}
    cov_truth = {m: np.empty(n_test) for m in models}
    horizon = max(max(len(y) for y in train), max(len(y) for y in test_true))
    example: dict[str, Any] = {}
    with progress_bar(n_test * 2, f"golf seed {seed}", progress) as bar:
        for name, mod in models.items():
            for j in range(n_test):
                T, m = len(test_true[j]), int(rows[j])
                pr = mod.predict(test_obs[j][:m], data.dt, n_samples=cfg.n_samples, rng=s_pred, horizon=horizon)
                mean, var = prediction_band(pr, horizon)
                rms[name][j] = 100.0 * rms_error(mean[:T], test_true[j], slice(m, T))
                rms_whole[name][j] = 100.0 * rms_error(mean[:T], test_true[j])
                cov_train[name][j] = _coverage(mean, var, train, 0)
                sd = np.sqrt(var[m:T])
                cov_truth[name][j] = float(np.mean(np.abs(test_true[j][m:T] - mean[m:T]) <= 2.0 * sd))
                if keep_example and j == cfg.example_test:
                    example[name] = (mean, var, mod.phase_.z(pr.alpha_mean, horizon, data.dt)[0])
                bar.update(1)
    res: dict[str, Any] = {
        "seed": int(seed), "data": data.summary(), "t_max": t_max, "phase": phase.to_dict(),
        "phi_over_mean_stroke": {"t_over_mean_duration": [0.0, 0.25, 0.5, 0.75, 1.0],
                                 "phi": phase.phi(np.array([0.0, 0.25, 0.5, 0.75, 1.0]) * durations.mean())},
        "alignment": {m: alignment(mod, data) for m, mod in models.items()}, "observed_rows": rows,
        "rms_cm": rms, "rms_whole_cm": rms_whole, "coverage_train_x": cov_train, "coverage_truth": cov_truth,
        "summary": {
            **{m: {"mean": float(np.mean(v)), "std": float(np.std(v))} for m, v in rms.items()},
            "two_better_fraction": float(np.mean(rms["two"] < rms["one"])),
            "coverage_train_x": {m: float(np.mean(v)) for m, v in cov_train.items()},
            "coverage_truth": {m: float(np.mean(v)) for m, v in cov_truth.items()},
        },
        "model": {m: model_summary(mod) for m, mod in models.items()},
    }
    if keep_example:
        j = cfg.example_test
        i = int(data.test_idx[j])
        res["example"] = {"pred": example, "truth": test_true[j], "observed": int(rows[j]), "train": train,
                          "phi": phase.phi(np.arange(horizon) * data.dt), "phase": phase.to_dict(),
                          "top_row": int(data.top_row[i]), "impact_row": int(data.impact_row[i]),
                          "dt": data.dt}
    return res


def _plot_fig12(path: Path, ex: dict[str, Any]) -> Path:
    """Fig. 12 analog: x, y, z over time, training strokes, ground truth, both predictions +- 2 sigma;
    a fourth panel with the two-parameter model's time basis phi(t) and both models' posterior-mean
    phase z(t) of the example."""
    from handover_sim.experiments import plots  # matplotlib only when a figure is made

    plt = plots.plt
    fig, axes = plt.subplots(1, 4, figsize=(19, 4.2))
    dt, truth, m = ex["dt"], ex["truth"], ex["observed"]
    for y in ex["train"]:
        for d in range(3):
            axes[d].plot(np.arange(len(y)) * dt, 100 * y[:, d], color="0.8", lw=0.6)
    labels = {"two": ("two phase parameters", "red"), "one": ("one phase parameter", "green")}
    for name in ("two", "one"):
        mean, var, z = ex["pred"][name]
        t = np.arange(len(mean)) * dt
        label, col = labels[name]
        for d in range(3):
            sd = np.sqrt(np.maximum(var[:, d], 0.0))
            axes[d].fill_between(t, 100 * (mean[:, d] - 2 * sd), 100 * (mean[:, d] + 2 * sd), color=col, alpha=0.2)
            axes[d].plot(t, 100 * mean[:, d], color=col, lw=1.5, label=f"{label} (mean +- 2 sigma)")
        axes[3].plot(t, z, color=col, lw=1.5, label=f"z(t), {label}")
    tt = np.arange(len(truth)) * dt
    for d, lab in enumerate(("x (cm, along the target line)", "y (cm, across)", "z (cm, up)")):
        axes[d].plot(tt, 100 * truth[:, d], "k--", lw=1, label="ground truth")
        axes[d].plot(tt[:m], 100 * truth[:m, d], "k", lw=3, label="observed")
        axes[d].axvline(tt[m - 1], color="k", lw=0.8)
        axes[d].set(xlabel="time (s)", ylabel=lab)
    phi = ex["phi"]
    tp = np.arange(len(phi)) * dt
    for p in range(phi.shape[1]):
        axes[3].plot(tp, phi[:, p], ls=":", lw=1.5, label=f"phi_{p + 1}(t) (two-parameter basis)")
    for r, what in ((ex["top_row"], "top"), (ex["impact_row"], "impact")):
        axes[3].axvline(r * dt, color="0.5", lw=0.8)
        axes[3].text(r * dt, 1.02, what, fontsize=7, ha="center")
    ph = ex["phase"]
    span = ph["t_max"] if ph.get("span") is None else ph["span"]
    width = ph["width"] if ph["width"] is not None else 1.0 / (ph["n_params"] - 1)
    axes[3].set(xlabel="time (s)", ylabel="phase z / basis value", ylim=(0, 1.08), xlim=(0, tp[-1]),
                title=f"phase basis: centres over [0, {span:.2f}] s, std {width:.2f} x span")
    axes[3].title.set_fontsize(8)
    axes[0].legend(fontsize=7)
    axes[3].legend(fontsize=7, loc="lower right")
    fig.suptitle("Golf putting: prediction after observing the backswing until before x's minimum (Fig. 12)")
    return plots.save_figure(fig, path)


def quick_config() -> GolfConfig:
    """A small variant (2 seeds, 12 train strokes, 20 EM iterations) for smoke runs and tests."""
    return GolfConfig(data=PuttingConfig(n_putters=3, strokes_per_putter=6, n_train=12), seeds=(0, 1),
                      em_max_iter=20, n_samples=30)


def run_golf(out_dir: str | os.PathLike | None, *, quick: bool = False, config: GolfConfig | None = None,
             progress: bool = True) -> dict[str, Any]:
    """Run the golf-putting experiment over ``config.seeds`` and write ``golf.json`` and
    ``fig12_golf.png`` to ``out_dir`` (None writes nothing).

    Parameters
    ----------
    out_dir : output folder (created).
    quick : use :func:`quick_config` (ignored when ``config`` is given).
    config : the experiment; default :class:`GolfConfig()`.
    progress : progress bars and a printed summary.

    Returns
    -------
    dict, the JSON's content: ``schema``, ``experiment``, ``config``, ``rms_definition``, ``paper_cm``,
    ``runs`` (one :func:`run_golf_seed` result per seed, without the example arrays), ``summary``
    (per seed and pooled means), ``figures``, ``wall_time_s``.
    """
    cfg = config or (quick_config() if quick else GolfConfig())
    t0 = time.perf_counter()
    runs = []
    example = None
    for k, s in enumerate(cfg.seeds):
        r = run_golf_seed(cfg, s, progress=progress, keep_example=(k == 0))
        if k == 0:
            example = r.pop("example")
        runs.append(r)
    per_seed = [{"seed": r["seed"], **r["summary"]} for r in runs]
    summary = {
        "per_seed": per_seed,
        "two_below_one_on_every_seed": all(p["two"]["mean"] < p["one"]["mean"] for p in per_seed),
        "two_covers_more_training_on_every_seed": all(
            p["coverage_train_x"]["two"] > p["coverage_train_x"]["one"] for p in per_seed),
        "mean_over_seeds": {m: {"mean": float(np.mean([p[m]["mean"] for p in per_seed])),
                                "std": float(np.mean([p[m]["std"] for p in per_seed]))} for m in ("one", "two")},
        "spread_of_seed_means": {m: {"min": float(np.min([p[m]["mean"] for p in per_seed])),
                                     "max": float(np.max([p[m]["mean"] for p in per_seed]))}
                                 for m in ("one", "two")},
    }
    res: dict[str, Any] = {
        "schema": f"handover_sim.golf/{SCHEMA_VERSION}",
        "experiment": "IV-C golf putting: one versus two phase parameters",
        "config": cfg, "quick": quick and config is None, "rms_definition": RMS_DEFINITION,
        "paper_cm": PAPER_CM, "runs": runs, "summary": summary,
    }
    figs: list[str] = []
    if out_dir is not None:
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        figs.append(str(_plot_fig12(out / "fig12_golf.png", example)))
    res["figures"] = figs
    res["wall_time_s"] = time.perf_counter() - t0
    if out_dir is not None:
        write_json(Path(out_dir) / "golf.json", res)
    if progress:
        print(format_golf(res))
    return jsonable(res)


def format_golf(res: dict[str, Any]) -> str:
    """Human-readable lines of :func:`run_golf`'s result."""
    lines = ["golf putting, RMS over the predicted rows (cm), mean +- std over test strokes:"]
    for p in res["summary"]["per_seed"]:
        lines.append(f"  seed {p['seed']}: two params {p['two']['mean']:.2f} +- {p['two']['std']:.2f}, "
                     f"one param {p['one']['mean']:.2f} +- {p['one']['std']:.2f}; +-2 sigma covers "
                     f"{100 * p['coverage_train_x']['two']:.0f}% vs {100 * p['coverage_train_x']['one']:.0f}% "
                     f"of the training strokes' x")
    ms = res["summary"]["mean_over_seeds"]
    lines.append(f"  over seeds: two {ms['two']['mean']:.2f} +- {ms['two']['std']:.2f}, one "
                 f"{ms['one']['mean']:.2f} +- {ms['one']['std']:.2f} (paper: two 18.93 +- 8.23, one 24.69 +- 13.52)")
    lines.append(f"  wall time {res['wall_time_s']:.1f} s")
    return "\n".join(lines)
