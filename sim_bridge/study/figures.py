"""The study's figures: violin plots like the paper's Fig. 5 (sigma) and Fig. 6 (e), section V-C.

Each group is a violin (when its values are not all equal) with the individual values on top,
jittered horizontally by a generator seeded with the study seed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from kp_promp.plotting import pyplot, save_figure
from sim_bridge.study.measures import demo_efforts
from sim_bridge.study.protocol import METHODS

__all__ = ["COLORS", "plot_effort", "plot_success"]

COLORS = {"KP": "tab:blue", "FT": "tab:orange", "demos": "tab:gray"}


def _violin(ax, values: Sequence[float], position: float, color: str, rng: np.random.Generator,
            log: bool = False) -> None:
    """A violin (when the values are not all equal) with the individual values on top."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        return
    data = np.log10(values) if log else values
    if np.unique(data).size > 1:
        body = ax.violinplot(data, [position], widths=0.7, showmedians=True, showextrema=False)
        for patch in body["bodies"]:
            patch.set_facecolor(color)
            patch.set_alpha(0.35)
        body["cmedians"].set_color(color)
    else:
        ax.plot([position - 0.3, position + 0.3], [data[0]] * 2, color=color)
    ax.scatter(position + rng.uniform(-0.12, 0.12, data.size), data, s=10, color=color, alpha=0.8, zorder=3)


def _legend(ax, plt, groups: Sequence[str]) -> None:
    ax.legend(handles=[plt.Line2D([], [], color=COLORS[g], marker="o", linestyle="", label=g) for g in groups])


def plot_success(summary: dict, path: Path, seed: int) -> None:
    """Fig. 5: sigma per method and number of demonstrations."""
    plt, rng = pyplot(), np.random.default_rng(seed)
    figure, ax = plt.subplots(figsize=(7, 4))
    models = summary["models"]
    for k, model in enumerate(models):
        for j, method in enumerate(METHODS):
            _violin(ax, summary["sigma"][model][method]["values"], 3 * k + j, COLORS[method], rng)
    ax.set_xticks([3 * k + 0.5 for k in range(len(models))], [f"{m} demonstrations" for m in models])
    ax.set_ylabel("cumulative success score sigma")
    ax.set_ylim(-0.5, 2 * summary["runs_per_model"] + 0.5)
    _legend(ax, plt, METHODS)
    ax.set_title("Success score per participant (cf. paper Fig. 5)")
    save_figure(figure, path)


def plot_effort(results: dict, summary: dict, path: Path, seed: int) -> None:
    """Fig. 6: e of the demonstrations (leftmost) and of the static reproductions, log scale."""
    plt, rng = pyplot(), np.random.default_rng(seed)
    figure, ax = plt.subplots(figsize=(8, 4))
    _violin(ax, demo_efforts(results), 0, COLORS["demos"], rng, log=True)
    labels, ticks = ["demonstrations"], [0.0]
    for k, model in enumerate(summary["models"]):
        for j, method in enumerate(METHODS):
            _violin(ax, summary["effort"][model][method]["values"], 2 + 3 * k + j, COLORS[method], rng, log=True)
        labels.append(f"{model} demonstrations")
        ticks.append(2.5 + 3 * k)
    ax.set_xticks(ticks, labels)
    ax.set_ylabel("acceleration effort e [log10 m^2/s^3]")
    _legend(ax, plt, (*METHODS, "demos"))
    ax.set_title("Acceleration effort of the static reproductions (cf. paper Fig. 6)")
    save_figure(figure, path)
