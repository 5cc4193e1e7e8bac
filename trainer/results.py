"""Writing a run's outputs: `summary.json`, `metrics.csv`, `config.json` and what a later run
can transfer (`trainer.experiments.runs` reads them back)."""

from __future__ import annotations

import csv
import json
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from trainer.transfer import save_learned

if TYPE_CHECKING:
    from trainer.schedule import RunResult


def _number(value: float | None) -> str:
    return "" if value is None else f"{value:g}"


METRIC_FIELDS: dict[str, tuple[str, Callable[[Any], object]]] = {
    "episode": ("episode", int),
    "phase": ("phase", str),
    "return": ("return_", lambda v: f"{v:g}"),
    "eval_return": ("eval_return", _number),
    "catastrophe": ("catastrophe", int),
    "cumulative_catastrophes": ("cumulative_catastrophes", int),
    "human_labels": ("human_labels", int),
    "blocker_decisions": ("blocker_decisions", int),
    "eval_catastrophes": ("eval_catastrophes", int),
}
"""`metrics.csv`'s columns: each the episode field it is read from (`trainer.schedule.
EpisodeRecord`'s, which a worker's stored episode shares) and how it is written."""

METRIC_COLUMNS = tuple(METRIC_FIELDS)

SHIELDED_COLUMNS = ("shielded_eval_return", "shielded_eval_catastrophes")
"""Appended with `shielded_eval` (the evaluation with the blocker in the loop): `eval_return` and
`eval_catastrophes` stay the unshielded policy's."""


def metric_row(record: Any) -> list[object]:
    """One episode's `METRIC_COLUMNS` as `metrics.csv` writes them: of a trainer's record, or of
    anything with the same fields (a worker's stored episode)."""
    return [write(getattr(record, name)) for name, write in METRIC_FIELDS.values()]


def save_run(out_dir: str | Path, result: RunResult) -> Path:
    """Writes a run's summary, per-episode metrics and resolved settings into `out_dir`."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.json").write_text(json.dumps(result.config.to_dict(), indent=2) + "\n")
    # Only a run evaluated with its shield (`shielded_eval`) has the two extra columns.
    shielded = any(
        getattr(r, "shielded_eval_catastrophes", None) is not None for r in result.records
    )
    with (out / "metrics.csv").open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(METRIC_COLUMNS + (SHIELDED_COLUMNS if shielded else ()))
        for r in result.records:
            row = metric_row(r)
            if shielded:
                row += [_number(r.shielded_eval_return), r.shielded_eval_catastrophes]
            writer.writerow(row)
    learned = getattr(result, "learned", None)  # a result built by hand may have none
    if learned is not None:  # for a later run's --transfer-from
        save_learned(out, learned, result.config.spec())
    # The summary last: its presence marks a finished run (the reproduce command resumes on it).
    (out / "summary.json").write_text(json.dumps(result.summary, indent=2) + "\n")
    return out
