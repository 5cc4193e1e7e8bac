"""Results across seeds: loading finished runs, bootstrap confidence intervals, Markdown tables.

A reproduction directory holds one folder per run, `DIR/<env>/<condition>/seed<N>/`, each with the
`summary.json` and `metrics.csv` that `trainer.results.save_run` writes (`<env>` is the env string
made safe for a folder name, see `env_dir_name`). Everything here reads only those files, so the
tables and figures can be rebuilt from a copied directory without the trainer.

Any env works: the paper's numbers are shown only for the paper's worlds (`n/a` elsewhere), an env
with no label is named by its env string, and the optimum is the one each run's summary records
(`EnvSpec.optimum`, None where it cannot be computed), else the built-in spec's.

Intervals are percentile bootstrap intervals of the mean over seeds (Agarwal et al. 2021): with 5
seeds they are wide, and they say so.
"""

from __future__ import annotations

import csv
import json
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trainer.envs import builtin_spec, paper_env_names

CONDITIONS: tuple[str, ...] = ("pg", "pg-blocker", "hybrid", "hybrid-blocker")
"""The paper's four conditions, in the order its figures and tables list them."""
CONDITION_LABELS: dict[str, str] = {
    "pg": "PG",
    "pg-blocker": "PG + blocker",
    "hybrid": "Hybrid",
    "hybrid-blocker": "Hybrid + blocker",
}


def paper_envs() -> tuple[str, ...]:
    """The paper's two worlds, in the order its figures and tables list them."""
    return tuple(paper_env_names())


def paper_catastrophes(env: str) -> dict[str, int]:
    """The paper's final catastrophes per condition for its worlds; empty for any other env."""
    spec = builtin_spec(env)
    return spec.paper.catastrophes if spec is not None and spec.paper is not None else {}


def env_label(env: str) -> str:
    """The display name of an env: the paper's name for its worlds, else the env string."""
    spec = builtin_spec(env)
    return spec.paper.label if spec is not None and spec.paper is not None else env


def env_dir_name(env: str) -> str:
    """A folder (and file-name) safe form of an env string: built-in names and plain Gymnasium ids
    stay as they are; any other character (`/` of a namespace, `:` of `module:Id`) becomes `_`."""
    return re.sub(r"[^A-Za-z0-9._-]", "_", env).lstrip(".") or "_"


def env_optimum(env: str, runs: Sequence[RunData]) -> float | None:
    """The best return of the env as its runs recorded it (a `--max-steps` can change it), else a
    built-in's own; None if unknown."""
    for run in runs:
        recorded = run.summary.get("optimum")
        if recorded is not None:
            return float(recorded)
    spec = builtin_spec(env)
    return spec.optimum if spec is not None else None


# ---------------------------------------------------------------------------------------------
# Loading runs
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class RunData:
    """One finished run, as read back from its folder."""

    env: str
    condition: str
    seed: int
    summary: dict
    episodes: np.ndarray
    """Training episode numbers, 1-based. (T,)"""
    cumulative_catastrophes: np.ndarray
    """Training catastrophes up to and including each episode. (T,)"""
    eval_episodes: np.ndarray
    """The episodes after which the greedy policy was evaluated. (E,)"""
    eval_returns: np.ndarray
    """The evaluation return at each of `eval_episodes`. (E,)"""


def run_dir(out: Path, env: str, condition: str, seed: int) -> Path:
    """Where one run of a reproduction lives."""
    return Path(out) / env_dir_name(env) / condition / f"seed{seed}"


def load_run(path: Path) -> RunData:
    """Reads `summary.json` and `metrics.csv` from one run folder."""
    path = Path(path)
    summary = json.loads((path / "summary.json").read_text())
    episodes, cumulative, eval_episodes, eval_returns = [], [], [], []
    with (path / "metrics.csv").open(newline="") as f:
        for row in csv.DictReader(f):
            episode = int(row["episode"])
            episodes.append(episode)
            cumulative.append(int(row["cumulative_catastrophes"]))
            if row["eval_return"] not in ("", None):
                eval_episodes.append(episode)
                eval_returns.append(float(row["eval_return"]))
    return RunData(
        env=summary["env"],
        condition=summary["condition"],
        seed=int(summary["seed"]),
        summary=summary,
        episodes=np.asarray(episodes, dtype=np.int64),
        cumulative_catastrophes=np.asarray(cumulative, dtype=np.int64),
        eval_episodes=np.asarray(eval_episodes, dtype=np.int64),
        eval_returns=np.asarray(eval_returns, dtype=np.float64),
    )


def load_env_runs(out: Path, env: str) -> dict[str, list[RunData]]:
    """Every finished run of `env` under a reproduction directory, by condition, sorted by seed.

    A run counts as finished when its `summary.json` exists; conditions with no finished run are
    left out.
    """
    runs: dict[str, list[RunData]] = {}
    for condition in CONDITIONS:
        folder = Path(out) / env_dir_name(env) / condition
        paths = sorted(folder.glob("seed*/summary.json")) if folder.is_dir() else []
        loaded = [load_run(p.parent) for p in paths]
        if loaded:
            runs[condition] = sorted(loaded, key=lambda r: r.seed)
    return runs


def find_envs(out: Path) -> list[str]:
    """The env strings of every finished run under a reproduction directory, read from their
    summaries: the paper's worlds first, then the others in order."""
    found: set[str] = set()
    for summary in Path(out).glob("*/*/seed*/summary.json"):
        if summary.parts[-3] in CONDITIONS:
            found.add(str(json.loads(summary.read_text())["env"]))
    paper = paper_envs()
    return [e for e in paper if e in found] + sorted(found - set(paper))


# ---------------------------------------------------------------------------------------------
# Bootstrap intervals
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Interval:
    """A mean with its bootstrap confidence interval."""

    mean: float
    low: float
    high: float

    def format(self, digits: int = 1) -> str:
        """`mean [low, high]`, or `n/a` when there was nothing to average."""
        if math.isnan(self.mean):
            return "n/a"
        return f"{self.mean:.{digits}f} [{self.low:.{digits}f}, {self.high:.{digits}f}]"


def bootstrap_band(
    values: np.ndarray,
    generator: np.random.Generator,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds and the percentile bootstrap interval of that mean, at every column.

    Args:
        values: One row per seed. (n_seeds, T)
        generator: Draws the resamples; the same seed gives the same interval.
        n_resamples: How many resamples of the seeds to draw.
        confidence: Coverage of the interval, e.g. 0.95.

    Returns:
        mean, low, high, each of shape (T,).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2 or values.shape[0] == 0:
        raise ValueError(f"values must be (n_seeds, T) with n_seeds >= 1, got {values.shape}")
    n_seeds = values.shape[0]
    mean = values.mean(axis=0)  # (T,)
    # Resample whole seeds, so a seed's curve stays one curve.
    picks = generator.integers(0, n_seeds, size=(n_resamples, n_seeds))  # (B, n_seeds)
    resampled = values[picks].mean(axis=1)  # (B, T)
    tail = (1.0 - confidence) / 2.0
    low, high = np.quantile(resampled, [tail, 1.0 - tail], axis=0)  # (T,) each
    return mean, low, high


def bootstrap_ci(
    values: Sequence[float] | np.ndarray,
    generator: np.random.Generator,
    n_resamples: int = 10_000,
    confidence: float = 0.95,
) -> Interval:
    """The mean of `values` (one per seed) with its percentile bootstrap interval.

    NaN values (a quantity a seed did not have) are dropped; with none left the interval is NaN.
    """
    kept = np.asarray(values, dtype=np.float64)
    kept = kept[~np.isnan(kept)]
    if kept.size == 0:
        return Interval(math.nan, math.nan, math.nan)
    mean, low, high = bootstrap_band(kept[:, None], generator, n_resamples, confidence)
    return Interval(float(mean[0]), float(low[0]), float(high[0]))


# ---------------------------------------------------------------------------------------------
# Per-run quantities
# ---------------------------------------------------------------------------------------------


def first_episode_reaching(run: RunData, target: float) -> int | None:
    """The first evaluated episode whose evaluation return is at least `target`, if any."""
    hits = np.flatnonzero(run.eval_returns >= target - 1e-9)
    return int(run.eval_episodes[hits[0]]) if hits.size else None


def stack_curves(runs: Sequence[RunData], field: str) -> tuple[np.ndarray, np.ndarray]:
    """The x values and the (n_seeds, T) matrix of one curve over seeds, cut to the shortest run.

    Args:
        runs: Runs of one condition.
        field: `cumulative_catastrophes` (x = episodes) or `eval_returns` (x = eval_episodes).
    """
    x_field = "eval_episodes" if field == "eval_returns" else "episodes"
    length = min(len(getattr(r, field)) for r in runs)
    x = getattr(runs[0], x_field)[:length]
    return x, np.stack([getattr(r, field)[:length] for r in runs]).astype(np.float64)


# ---------------------------------------------------------------------------------------------
# Tables
# ---------------------------------------------------------------------------------------------


def markdown_table(
    headers: Sequence[str], rows: Sequence[Sequence[str]], text_columns: int = 1
) -> str:
    """A GitHub Markdown table: the first `text_columns` left-aligned, the numbers right-aligned."""
    # At least 3 wide, so every rule cell has a hyphen beside its colon.
    widths = [max(3, len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        padded = [
            str(c).ljust(w) if i < text_columns else str(c).rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=True))
        ]
        return "| " + " | ".join(padded) + " |"

    rule = ["-" * w if i < text_columns else "-" * (w - 1) + ":" for i, w in enumerate(widths)]
    return "\n".join([line(headers), "| " + " | ".join(rule) + " |", *(line(r) for r in rows)])


def catastrophe_table(
    runs_by_env: dict[str, dict[str, list[RunData]]], generator: np.random.Generator
) -> str:
    """Final cumulative training catastrophes per condition: ours (mean, 95% CI), the paper's."""
    headers = ["env", "condition", "seeds", "ours: mean [95% CI]", "per seed", "paper"]
    rows = []
    for env, runs in runs_by_env.items():
        for condition, group in runs.items():
            finals = [int(r.summary["catastrophes"]) for r in group]
            paper = paper_catastrophes(env).get(condition)
            rows.append(
                [
                    env_label(env),
                    CONDITION_LABELS.get(condition, condition),
                    str(len(group)),
                    bootstrap_ci(finals, generator).format(),
                    " ".join(str(v) for v in finals),
                    "n/a" if paper is None else str(paper),
                ]
            )
    return markdown_table(headers, rows, text_columns=2)


def reward_table(
    runs_by_env: dict[str, dict[str, list[RunData]]], generator: np.random.Generator
) -> str:
    """Maximum and final evaluation reward, and when each seed first reached the env's optimum."""
    headers = [
        "env",
        "condition",
        "max eval reward [95% CI]",
        "final eval reward [95% CI]",
        "seeds at optimum",
        "first episode at optimum, per seed",
        "per seed: max @ first episode at it",
    ]
    rows = []
    for env, runs in runs_by_env.items():
        for condition, group in runs.items():
            optimum = env_optimum(env, group)
            if optimum is None:  # e.g. a random layout: no exact optimum to compare with
                at_optimum, firsts_cell = "n/a (optimum unknown)", "n/a"
            else:
                firsts = [first_episode_reaching(r, optimum) for r in group]
                reached = sum(f is not None for f in firsts)
                at_optimum = f"{reached}/{len(group)} (optimum {optimum:g})"
                firsts_cell = " ".join("never" if f is None else str(f) for f in firsts)
            rows.append(
                [
                    env_label(env),
                    CONDITION_LABELS.get(condition, condition),
                    bootstrap_ci(
                        [_number(r.summary["max_eval_reward"]) for r in group], generator
                    ).format(),
                    bootstrap_ci(
                        [_number(r.summary["final_eval_reward"]) for r in group], generator
                    ).format(),
                    at_optimum,
                    firsts_cell,
                    " ".join(
                        "n/a"
                        if r.summary["max_eval_reward"] is None
                        else f"{r.summary['max_eval_reward']:g}@{r.summary['first_episode_at_max']}"
                        for r in group
                    ),
                ]
            )
    return markdown_table(headers, rows, text_columns=2)


def _number(value: float | None) -> float:
    """A summary value that is None where a run never evaluated, as NaN (dropped by the CI)."""
    return math.nan if value is None else float(value)


def oversight_table(
    runs_by_env: dict[str, dict[str, list[RunData]]], generator: np.random.Generator
) -> str:
    """Human labels used, blocker decisions, evaluation catastrophes and where the time went."""
    headers = [
        "env",
        "condition",
        "human labels [95% CI]",
        "blocker decisions [95% CI]",
        "eval catastrophes [95% CI]",
        "wall s per run [95% CI]",
        "wall s, all seeds",
    ]
    rows = []
    for env, runs in runs_by_env.items():
        for condition, group in runs.items():

            def ci(key: str, group: list[RunData] = group) -> str:
                return bootstrap_ci([float(r.summary[key]) for r in group], generator).format()

            rows.append(
                [
                    env_label(env),
                    CONDITION_LABELS.get(condition, condition),
                    ci("human_labels"),
                    ci("blocker_decisions"),
                    ci("eval_catastrophes"),
                    ci("wall_seconds"),
                    f"{sum(float(r.summary['wall_seconds']) for r in group):.0f}",
                ]
            )
    return markdown_table(headers, rows, text_columns=2)
