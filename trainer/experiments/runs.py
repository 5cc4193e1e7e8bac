"""A reproduction directory and the finished runs in it, read back from their files.

A reproduction directory holds one folder per run, `DIR/<env>/<condition>/seed<N>/`, each with the
`summary.json` and `metrics.csv` that `trainer.results.save_run` writes (`<env>` is the env string
made safe for a folder name, see `env_dir_name`). Everything here reads only those files, so the
tables and figures can be rebuilt from a copied directory without the trainer.

Any env works: the paper's numbers are shown only for the paper's worlds (`n/a` elsewhere), an env
with no label is named by its env string, and the optimum is the one each run's summary records
(`EnvSpec.optimum`, None where it cannot be computed), else the built-in spec's.

"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from trainer.envs import builtin_spec, paper_env_names
from trainer.settings import CONDITIONS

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
    with (path / "metrics.csv").open(newline="") as f:
        return run_data(summary, csv.DictReader(f))


def run_data(summary: dict, rows: Iterable[Mapping[str, str]]) -> RunData:
    """A finished run from its summary and its `metrics.csv` rows (column name to text, as
    `trainer.results.metric_row` writes them), wherever they were kept: a run folder or a
    worker's database."""
    episodes, cumulative, eval_episodes, eval_returns = [], [], [], []
    for row in rows:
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


def by_condition(runs: Iterable[RunData]) -> dict[str, list[RunData]]:
    """Runs grouped by condition, in `CONDITIONS` order, each group sorted by seed; conditions
    with no run are left out."""
    grouped: dict[str, list[RunData]] = {}
    for run in sorted(runs, key=lambda r: (CONDITIONS.index(r.condition), r.seed)):
        grouped.setdefault(run.condition, []).append(run)
    return grouped


def load_env_runs(out: Path, env: str) -> dict[str, list[RunData]]:
    """Every finished run of `env` under a reproduction directory, by condition, sorted by seed.

    A run counts as finished when its `summary.json` exists; conditions with no finished run are
    left out.
    """
    loaded = []
    for condition in CONDITIONS:
        folder = Path(out) / env_dir_name(env) / condition
        paths = sorted(folder.glob("seed*/summary.json")) if folder.is_dir() else []
        loaded += [load_run(p.parent) for p in paths]
    return by_condition(loaded)


def find_envs(out: Path) -> list[str]:
    """The env strings of every finished run under a reproduction directory, read from their
    summaries: the paper's worlds first, then the others in order."""
    found: set[str] = set()
    for summary in Path(out).glob("*/*/seed*/summary.json"):
        if summary.parts[-3] in CONDITIONS:
            found.add(str(json.loads(summary.read_text())["env"]))
    paper = paper_envs()
    return [e for e in paper if e in found] + sorted(found - set(paper))
