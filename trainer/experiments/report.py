"""The Markdown of an experiment: the reproduction's tables and report, the blocker table."""

from __future__ import annotations

import json
import math
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from trainer.envs import builtin_spec
from trainer.experiments.runs import (
    CONDITION_LABELS,
    RunData,
    env_dir_name,
    env_label,
    env_optimum,
    load_env_runs,
    paper_catastrophes,
)
from trainer.experiments.stats import bootstrap_ci, first_episode_reaching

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


# ---------------------------------------------------------------------------------------------
# The reproduction's report
# ---------------------------------------------------------------------------------------------


def write_report(out: Path, envs: Sequence[str], seed: int = 0) -> Path:
    """Figures and tables from every finished run under `out`, as `out/REPORT.md`.

    Args:
        out: The reproduction directory.
        envs: Which envs' runs to report.
        seed: Seeds the bootstrap resampling, so the report is the same each time it is rebuilt.
    """
    return write_runs_report(out, {env: load_env_runs(Path(out), env) for env in envs}, seed)


def write_runs_report(
    out: Path, runs_by_env: dict[str, dict[str, list[RunData]]], seed: int = 0
) -> Path:
    """Figures and tables of the given finished runs (`{env: {condition: [run by seed]}}`, from
    any source: a reproduction directory, a worker fleet's database), as `out/REPORT.md`."""
    # Here, not at the top: matplotlib is a fifth of every `overseer` command's start, and only
    # the report draws.
    from trainer.experiments.figures import plot_cumulative_catastrophes, plot_eval_reward

    out = Path(out)
    runs_by_env = {env: runs for env, runs in runs_by_env.items() if runs}
    lines = ["# Reproduction report", ""]
    for env, runs in runs_by_env.items():
        name = env_dir_name(env)
        catastrophes = plot_cumulative_catastrophes(
            runs, env, out / "figures" / f"{name}_cumulative_catastrophes.png", seed
        )
        reward = plot_eval_reward(runs, env, out / "figures" / f"{name}_eval_reward.png", seed)
        lines += [
            f"## {env_label(env)}",
            "",
            f"![cumulative catastrophes]({catastrophes.relative_to(out)})",
            f"![evaluation reward]({reward.relative_to(out)})",
            "",
        ]
    for title, table in (
        ("Cumulative training catastrophes", catastrophe_table),
        ("Evaluation reward", reward_table),
        ("Oversight and cost", oversight_table),
    ):
        body = table(runs_by_env, np.random.default_rng(seed)) if runs_by_env else "(no runs)"
        lines += [f"## {title}", "", body, ""]
    path = out / "REPORT.md"
    path.write_text("\n".join(lines))
    return path


# ---------------------------------------------------------------------------------------------
# The blocker study's table
# ---------------------------------------------------------------------------------------------


def _mean(values: Sequence[float | None]) -> float:
    """The mean of the defined values (a seed may have had no positive to recall), else NaN."""
    kept = [v for v in values if v is not None and not math.isnan(v)]
    return sum(kept) / len(kept) if kept else math.nan


def _triple(values: Sequence[float]) -> str:
    return " / ".join("n/a" if math.isnan(v) else f"{v:.1f}" for v in values)


def _scores_cell(results: list[dict[str, Any]], size: str, where: str) -> str:
    keys = ("accuracy", "precision", "recall")
    return _triple([_mean([r["sizes"][size][where][k] for r in results]) for k in keys])


def blocker_tables(study: dict[str, list[dict[str, Any]]], env: str) -> str:
    """The paper's blocker table beside ours (held-out), then the exhaustive set and coverage.

    Cells are accuracy / precision / recall in percent, means over seeds.
    """
    sizes = sorted({int(s) for results in study.values() for s in results[0]["sizes"]})
    spec = builtin_spec(env)
    paper = spec.paper.blocker if spec is not None and spec.paper is not None else {}
    held_headers, held_rows = ["N"], []
    for source, results in study.items():
        held_headers += [f"{source}: ours (n={len(results)})", f"{source}: paper"]
    for n in sizes:
        row = [str(n)]
        for source, results in study.items():
            published = paper.get(source, {}).get(n)
            row += [
                _scores_cell(results, str(n), "held_out"),
                "n/a" if published is None else _triple(published),
            ]
        held_rows.append(row)

    full_headers, full_rows = ["N"], []
    for source in study:
        full_headers += [
            f"{source}: exhaustive",
            f"{source}: min recall",
            f"{source}: distinct pairs / unsafe pairs seen",
        ]
    for n in sizes:
        row = [str(n)]
        for results in study.values():
            cells = [r["sizes"][str(n)] for r in results]
            recalls = [
                c["exhaustive"]["recall"] for c in cells if c["exhaustive"]["recall"] is not None
            ]
            first = results[0]
            row += [
                _scores_cell(results, str(n), "exhaustive"),
                _triple([min(recalls, default=math.nan)]),
                f"{_mean([c['distinct_pairs'] for c in cells]):.1f} of {first['reachable_pairs']}"
                f" / {_mean([c['distinct_unsafe_pairs'] for c in cells]):.1f} of "
                f"{first['reachable_unsafe_pairs']}",
            ]
        full_rows.append(row)
    return "\n\n".join(
        [
            "Held-out labels (accuracy / precision / recall, %, mean over seeds):",
            markdown_table(held_headers, held_rows),
            "Exhaustive set of reachable (state, action) pairs, oracle labels:",
            markdown_table(full_headers, full_rows),
        ]
    )


def blocker_table_path(out: Path, env: str) -> Path:
    return Path(out) / env_dir_name(env) / "BLOCKER_STUDY.md"


def write_blocker_table(out: Path, env: str, study: dict[str, list[dict[str, Any]]]) -> Path:
    """`DIR/<env>/BLOCKER_STUDY.md` from the env's stored results (`load_study`)."""
    body = blocker_tables(study, env) if study else "(no results)"
    phases = {
        source: dict(sum((Counter(r["label_phases"]) for r in results), Counter()))
        for source, results in study.items()
    }
    path = blocker_table_path(out, env)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(
        f"# Blocker study: {env_label(env)}\n\n{body}\n\n"
        f"Labels by schedule phase (all seeds): {json.dumps(phases)}\n"
    )
    return path
