"""Figures of the experiments (matplotlib, Agg backend, PNG written atomically).

Every ``plot_*`` function draws one figure from plain arrays, writes it to ``path`` (a temporary file
renamed into place) and returns the path. None of them computes results; the experiments do.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from handover_sim._io import atomic_path  # noqa: E402

__all__ = [
    "save_figure",
    "plot_letter_dataset",
    "plot_phase_posterior",
    "plot_letter_predictions",
    "plot_rms_curves",
    "plot_gapped_training",
    "plot_approximations",
    "plot_phase_model_comparison",
]

_XY = ("x", "y")


def save_figure(fig: plt.Figure, path: str | os.PathLike, *, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG to ``path`` atomically (temporary file in the same folder, then rename),
    close it and return the path."""
    path = Path(path)
    try:
        with atomic_path(path, suffix=".png") as tmp:
            fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    return path


def plot_letter_dataset(path: str | os.PathLike, trajectories: Sequence[np.ndarray], dt: float, *,
                        title: str = 'Letters "a" (Fig. 2)', max_shown: int = 20) -> Path:
    """Fig. 2: letters in the plane and their x coordinate over time.

    trajectories : list of (T_i, 2) arrays; dt : step in s.
    """
    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.2))
    for y in list(trajectories)[:max_shown]:
        a0.plot(y[:, 0], y[:, 1], lw=0.8)
        a1.plot(np.arange(len(y)) * dt, y[:, 0], lw=0.8)
    a0.set(xlabel="x", ylabel="y", aspect="equal", title=title)
    a1.set(xlabel="time (s)", ylabel="x", title="x over time")
    return save_figure(fig, path)


def plot_phase_posterior(path: str | os.PathLike, alpha_samples: np.ndarray,
                         weights_by_percent: Mapping[float, np.ndarray], true_alpha: float) -> Path:
    """Fig. 3: p(alpha | D) over the sampled alphas after observing several percentages.

    alpha_samples : (S,) sampled phase parameters (1/s); weights_by_percent : {percent: (S,) normalized
    weights}; true_alpha : the ground-truth alpha (red line). Darker curve = larger observed part.
    The density is drawn as the normalized weights divided by the mean spacing of the sorted samples.
    """
    a = np.asarray(alpha_samples, float).ravel()
    order = np.argsort(a)
    spacing = max(np.ptp(a) / max(len(a) - 1, 1), 1e-12)
    fig, ax = plt.subplots(figsize=(7, 4))
    pcts = sorted(weights_by_percent)
    cmap = plt.get_cmap("Greys")
    for i, p in enumerate(pcts):
        w = np.asarray(weights_by_percent[p], float).ravel()
        ax.plot(a[order], w[order] / spacing, "-o", ms=2.5, lw=1.2,
                color=cmap(0.35 + 0.65 * (i + 1) / len(pcts)), label=f"{p:g}% observed")
    ax.axvline(true_alpha, color="red", lw=1.5, label="true alpha")
    ax.set(xlabel="alpha (1/s)", ylabel="p(alpha | D)", title="Phase estimation (Fig. 3)")
    ax.legend(fontsize=8)
    return save_figure(fig, path)


def plot_letter_predictions(path: str | os.PathLike, truth: np.ndarray, dt: float,
                            predictions: Mapping[float, tuple[np.ndarray, np.ndarray]],
                            n_observed: Mapping[float, int], *, title: str = "Predictions (Fig. 4)"
                            ) -> Path:
    """Fig. 4: prediction mean +- 2 sigma after observing given percentages vs the ground truth.

    truth : (T, 2); predictions : {percent: (mean (T, 2), var (T, 2))}; n_observed : {percent: rows}.
    One column per percentage: the letter in the plane, then x(t) and y(t).
    """
    pcts = sorted(predictions)
    fig, axes = plt.subplots(3, len(pcts), figsize=(5 * len(pcts), 9), squeeze=False)
    t = np.arange(len(truth)) * dt
    for c, p in enumerate(pcts):
        mean, var = predictions[p]
        m = n_observed[p]
        ax = axes[0, c]
        ax.plot(truth[:, 0], truth[:, 1], "k--", lw=1, label="ground truth")
        ax.plot(mean[:, 0], mean[:, 1], "b", lw=1.5, label="prediction")
        ax.plot(truth[:m, 0], truth[:m, 1], "r", lw=2.5, label="observed")
        ax.set(aspect="equal", title=f"{p:g}% observed", xlabel="x", ylabel="y")
        ax.legend(fontsize=7)
        for r, d in enumerate((0, 1), start=1):
            ax = axes[r, c]
            sd = np.sqrt(np.maximum(var[:, d], 0.0))
            ax.fill_between(t, mean[:, d] - 2 * sd, mean[:, d] + 2 * sd, color="b", alpha=0.2)
            ax.plot(t, truth[:, d], "k--", lw=1)
            ax.plot(t, mean[:, d], "b", lw=1.5)
            ax.axvline(t[m - 1], color="r", lw=1)
            ax.set(xlabel="time (s)", ylabel=_XY[d])
    fig.suptitle(title)
    return save_figure(fig, path)


def plot_rms_curves(path: str | os.PathLike, percents: Sequence[float],
                    curves: Mapping[str, tuple[np.ndarray, np.ndarray]], *, title: str,
                    ylabel: str = "RMS error (letter units)",
                    colors: Sequence[str] = ("C0", "C3", "C2", "C1")) -> Path:
    """Fig. 5 / Fig. 10: RMS error vs observed part, mean with a +- 1 std band per curve.

    percents : (P,); curves : {label: (mean (P,), std (P,))}; colors : one per curve, in order.
    """
    x = np.asarray(percents, float)
    fig, ax = plt.subplots(figsize=(7, 4))
    for (label, (mu, sd)), col in zip(curves.items(), colors):
        mu, sd = np.asarray(mu, float), np.asarray(sd, float)
        ax.plot(x, mu, color=col, lw=1.5, label=label)
        ax.fill_between(x, mu - sd, mu + sd, color=col, alpha=0.2)
    ax.set(xlabel="observed part (%)", ylabel=ylabel, title=title, ylim=(0, None))
    ax.legend()
    return save_figure(fig, path)


def plot_gapped_training(path: str | os.PathLike, gapped: Sequence[np.ndarray],
                         truth: Sequence[np.ndarray], dt: float) -> Path:
    """Fig. 8: training trajectories with missing data (NaN rows); the removed part dotted grey.

    gapped, truth : lists of (T_i, 2).
    """
    n = len(gapped)
    fig, axes = plt.subplots(2, n, figsize=(4 * n, 7), squeeze=False)
    for c, (g, y) in enumerate(zip(gapped, truth)):
        miss = np.isnan(g[:, 0])
        frac = miss.mean()
        ax = axes[0, c]
        ax.plot(y[:, 0], y[:, 1], ":", color="0.6", lw=1, label="removed")
        ax.plot(g[:, 0], g[:, 1], "b", lw=1.3, label="observed")
        ax.set(aspect="equal", title=f"{miss.sum()} of {len(g)} steps missing ({100 * frac:.0f}%)")
        ax.legend(fontsize=7)
        t = np.arange(len(g)) * dt
        ax = axes[1, c]
        ax.plot(t, y[:, 0], ":", color="0.6", lw=1)
        ax.plot(t, g[:, 0], "b", lw=1.3)
        ax.set(xlabel="time (s)", ylabel="x")
    fig.suptitle("Training trajectories with missing data points (Fig. 8)")
    return save_figure(fig, path)


def plot_approximations(path: str | os.PathLike, gapped: np.ndarray, truth: np.ndarray,
                        approximations: Mapping[str, np.ndarray], dt: float) -> Path:
    """Fig. 9: a gapped training trajectory approximated by each method (one panel per method).

    gapped, truth : (T, 2); approximations : {label: (T, 2)}.
    """
    n = len(approximations)
    fig, axes = plt.subplots(2, n, figsize=(5 * n, 8), squeeze=False)
    t = np.arange(len(truth)) * dt
    for c, (label, ap) in enumerate(approximations.items()):
        ax = axes[0, c]
        ax.plot(truth[:, 0], truth[:, 1], ":", color="0.6", lw=1, label="removed part (truth)")
        ax.plot(gapped[:, 0], gapped[:, 1], "k", lw=2, alpha=0.5, label="observed")
        ax.plot(ap[:, 0], ap[:, 1], "C3", lw=1.5, label="approximation")
        ax.set(aspect="equal", title=label)
        ax.legend(fontsize=7)
        ax = axes[1, c]
        ax.plot(t, truth[:, 0], ":", color="0.6", lw=1)
        ax.plot(t, gapped[:, 0], "k", lw=2, alpha=0.5)
        ax.plot(t, ap[:, 0], "C3", lw=1.5)
        ax.set(xlabel="time (s)", ylabel="x")
    fig.suptitle("Approximation of a training trajectory with missing data (Fig. 9)")
    return save_figure(fig, path)


def plot_phase_model_comparison(path: str | os.PathLike, truth: np.ndarray, n_observed: int,
                                predictions: Mapping[str, tuple[np.ndarray, np.ndarray]], dt: float,
                                *, train: Sequence[np.ndarray] = (), title: str = "") -> Path:
    """Fig. 11: prediction mean +- 2 sigma of several models after observing ``n_observed`` rows.

    truth : (T, 2); predictions : {label: (mean (T, 2), var (T, 2))} (first red, second green, as in
    the paper); train : optional training trajectories drawn in light grey.
    """
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    t = np.arange(len(truth)) * dt
    cols = ("red", "green", "blue", "orange")
    for y in train:
        axes[0].plot(y[:, 0], y[:, 1], color="0.85", lw=0.6)
        for d in (0, 1):
            axes[1 + d].plot(np.arange(len(y)) * dt, y[:, d], color="0.85", lw=0.6)
    axes[0].plot(truth[:, 0], truth[:, 1], "k--", lw=1, label="ground truth")
    for (label, (mean, var)), col in zip(predictions.items(), cols):
        axes[0].plot(mean[:, 0], mean[:, 1], color=col, lw=1.5, label=label)
        for d in (0, 1):
            sd = np.sqrt(np.maximum(var[:, d], 0.0))
            axes[1 + d].fill_between(t, mean[:, d] - 2 * sd, mean[:, d] + 2 * sd, color=col, alpha=0.2)
            axes[1 + d].plot(t, mean[:, d], color=col, lw=1.5, label=label)
    axes[0].plot(truth[:n_observed, 0], truth[:n_observed, 1], "k", lw=3, label="observed")
    axes[0].set(aspect="equal", xlabel="x", ylabel="y")
    axes[0].legend(fontsize=7)
    for d in (0, 1):
        ax = axes[1 + d]
        ax.plot(t, truth[:, d], "k--", lw=1)
        ax.axvline(t[n_observed - 1], color="k", lw=1)
        ax.set(xlabel="time (s)", ylabel=_XY[d])
    axes[1].legend(fontsize=7)
    fig.suptitle(title or "Prediction (mean +- 2 sigma) after observing part of a test trajectory (Fig. 11)")
    return save_figure(fig, path)
