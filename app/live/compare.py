"""The comparison page: several runs' training curves overlaid, and a row of numbers per run."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app.errors import NotFoundError
from app.live import page
from app.live.charts import Series, lines_chart, series_style
from app.models import EpisodeMetric, Run
from app.services.runs import episode_metrics, run_spec

MAX_RUNS = 12
"""More lines than this stop being readable on one chart."""
ACCEPTED = "runs must be run ids separated by commas, e.g. ?runs=1,2"
_RUN_ID = re.compile(r"[0-9]+")
_LARGEST_ID = 2**63 - 1  # SQLite's INTEGER; a larger number cannot be a stored run


def parse_run_ids(values: Sequence[str]) -> list[int]:
    """Run ids from `runs` query values, each one id or a comma-separated list (`1,2`).

    Repeated ids count once, in their first place; empty pieces (`1,,2`, a trailing comma) are
    skipped.

    Raises:
        ValueError: a piece is not a run id, there is none, or there are more than `MAX_RUNS`.
    """
    ids: list[int] = []
    for value in values:
        for piece in value.split(","):
            piece = piece.strip()
            if not piece:
                continue
            if not _RUN_ID.fullmatch(piece):
                raise ValueError(f"{piece!r} is not a run id: {ACCEPTED}")
            if int(piece) not in ids:
                ids.append(int(piece))
    if not ids:
        raise ValueError(f"no runs chosen to compare: {ACCEPTED}")
    if len(ids) > MAX_RUNS:
        raise ValueError(f"at most {MAX_RUNS} runs can be compared at once; got {len(ids)}")
    return ids


def get_runs(session: Session, run_ids: Sequence[int]) -> list[Run]:
    """The runs in the given order; raises NotFoundError naming every id that is not stored."""
    found = {i: session.get(Run, i) if i <= _LARGEST_ID else None for i in run_ids}
    missing = [str(i) for i, run in found.items() if run is None]
    if missing:
        noun = "run" if len(missing) == 1 else "runs"
        raise NotFoundError(f"unknown {noun} {', '.join(missing)}")
    return [run for run in found.values() if run is not None]


@dataclass(frozen=True)
class RunRow:
    """One run's line style and numbers on the comparison page."""

    run: Run
    label: str
    colour: str
    dash: str
    max_eval_reward: float | None
    """The best evaluation return so far; None before the first evaluation."""
    first_at_max: int | None
    """The first episode whose evaluation reached `max_eval_reward`."""


def _row(index: int, run: Run, metrics: Sequence[EpisodeMetric]) -> RunRow:
    colour, dash = series_style(index)
    evals = page.reward_points(metrics)
    best = max((v for _, v in evals), default=None)
    first = next((int(e) for e, v in evals if v == best), None)
    label = f"run {run.id} · {run.env} · {run.condition} · seed {run.seed}"
    return RunRow(run, label, colour, dash, best, first)


def compare_context(session: Session, run_ids: Sequence[int]) -> dict[str, Any]:
    """The two overlaid charts and the table rows of the runs, in the order asked for.

    Raises:
        NotFoundError: some id is not a stored run.
    """
    runs = get_runs(session, run_ids)
    rows: list[RunRow] = []
    curves: list[page.Curves] = []
    for i, run in enumerate(runs):
        # One run's episodes at a time, thinned as the run page's are (`page.MAX_POINTS` a
        # curve): 12 runs of 100 000 episodes once made 21 MB of HTML.
        metrics = episode_metrics(session, run.id)
        rows.append(_row(i, run, metrics))
        curves.append(page.Curves.empty(run.total_episodes))
        curves[-1].add(metrics)
        del metrics
    x_max = max(run.total_episodes for run in runs)

    def series(points: list[list[tuple[float, float]]]) -> list[Series]:
        return [
            Series(p, row.colour, row.label, str(row.run.id), row.dash)
            for p, row in zip(points, rows, strict=True)
        ]

    rewards = [list(c.rewards.values()) for c in curves]
    reward_chart = lines_chart(
        series(rewards),
        "Evaluation reward",
        x_max,
        page.reward_range([run_spec(run) for run in runs], [v for p in rewards for _, v in p]),
        chart_id="chart-reward",
    )
    catastrophe_chart = lines_chart(
        series([list(c.catastrophes.values()) for c in curves]),
        "Cumulative training catastrophes",
        x_max,
        page.catastrophe_range(run.catastrophes for run in runs),
        chart_id="chart-catastrophes",
    )
    return {
        "rows": rows,
        "run_ids": ",".join(str(run.id) for run in runs),
        "reward_chart": reward_chart,
        "catastrophe_chart": catastrophe_chart,
    }
