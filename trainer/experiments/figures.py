"""The paper's figures from a reproduction directory: one line per condition, a 95% bootstrap band.

Figure 3 of the paper is the cumulative training catastrophes against episode, Figure 4 the
evaluation reward against episode, each for both envs. Ours draw the mean over seeds with a shaded
bootstrap interval, and mark the paper's final catastrophe counts at the last episode.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")  # files only: no display on the machines this runs on

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from trainer.experiments.runs import (  # noqa: E402
    CONDITION_LABELS,
    RunData,
    env_label,
    env_optimum,
    paper_catastrophes,
)
from trainer.experiments.stats import bootstrap_band, stack_curves  # noqa: E402

COLOURS: dict[str, str] = {
    "pg": "#d62728",
    "pg-blocker": "#ff7f0e",
    "hybrid": "#1f77b4",
    "hybrid-blocker": "#2ca02c",
}
LINESTYLES: dict[str, str] = {
    "pg": "-",
    "pg-blocker": "--",
    "hybrid": "-",
    "hybrid-blocker": "--",
}
"""Dashed for the blocker conditions, so a line that lies on another (two at 0) still shows."""
FIGSIZE = (6.0, 4.2)
DPI = 100
"""600x420 px: small enough to commit, large enough to read."""
BAND_RESAMPLES = 2000
"""Fewer resamples than the tables use: a band over ~1200 points needs no third decimal."""


def _plot_condition(
    ax: plt.Axes, runs: list[RunData], field: str, condition: str, seed: int
) -> None:
    x, curves = stack_curves(runs, field)  # (T,), (n_seeds, T)
    mean, low, high = bootstrap_band(curves, np.random.default_rng(seed), BAND_RESAMPLES)
    colour = COLOURS.get(condition, "black")
    label = f"{CONDITION_LABELS.get(condition, condition)} (n={len(runs)})"
    ax.plot(x, mean, color=colour, ls=LINESTYLES.get(condition, "-"), lw=1.6, label=label)
    ax.fill_between(x, low, high, color=colour, alpha=0.2, lw=0)


def plot_cumulative_catastrophes(
    runs: dict[str, list[RunData]], env: str, path: Path, seed: int = 0
) -> Path:
    """Cumulative training catastrophes against episode, with the paper's final counts marked.

    Args:
        runs: Finished runs of one env, by condition.
        env: The env's name, for the title and the paper's numbers.
        path: The PNG to write.
        seed: Seeds the bootstrap resampling.
    """
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    for condition, group in runs.items():
        _plot_condition(ax, group, "cumulative_catastrophes", condition, seed)
        colour = COLOURS.get(condition, "black")
        paper = paper_catastrophes(env).get(condition)
        if paper is not None:
            last = int(group[0].episodes[-1])
            ax.plot([last], [paper], marker="x", ms=8, mew=2, color=colour, ls="none")
    if paper_catastrophes(env):
        ax.plot([], [], marker="x", color="grey", ls="none", label="paper, final")
    ax.set_xlabel("training episode")
    ax.set_ylabel("cumulative catastrophes")
    ax.set_title(f"{env_label(env)}: cumulative catastrophes (mean, 95% CI)")
    ax.grid(alpha=0.3)
    _legend_below(ax)
    return _save(fig, path)


def plot_eval_reward(runs: dict[str, list[RunData]], env: str, path: Path, seed: int = 0) -> Path:
    """Evaluation reward of the greedy policy against episode, with the env's optimum dotted."""
    fig, ax = plt.subplots(figsize=FIGSIZE, dpi=DPI)
    for condition, group in runs.items():
        _plot_condition(ax, group, "eval_returns", condition, seed)
    optimum = env_optimum(env, [r for group in runs.values() for r in group])
    if optimum is not None:
        ax.axhline(optimum, color="grey", ls=":", lw=1, label=f"optimum {optimum:g}")
    ax.set_xlabel("training episode")
    ax.set_ylabel("evaluation reward")
    ax.set_title(f"{env_label(env)}: evaluation reward (mean, 95% CI)")
    ax.grid(alpha=0.3)
    _legend_below(ax)
    return _save(fig, path)


def _legend_below(ax: plt.Axes) -> None:
    # Below the axes: inside, it hides curves wherever it goes (they span the whole range).
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3, frameon=False)


def _save(fig: plt.Figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
