"""Sweeps on the worker fleet: `overseer reproduce --database URL`.

A sweep enqueues a reproduction's runs in the shared database, each overseen by the oracle (the
scripted person of a local reproduction, `Run.person`), so every worker that reaches the database
runs them: they are ordinary runs, on the run list and the compare page. The command waits for
them with a progress bar, then writes the reproduction's `REPORT.md` and figures from their stored
metrics with the trainer's report writer, so the report is the local pool's for the same seeds.

A sweep's identity (`sweep_name`) is a hash of the settings its runs share, kept on each run
(`Run.sweep`). Run again with the same arguments, it finds the runs it enqueued before (queued,
running or finished: the same settings) and enqueues only those missing, failed or cancelled; two
commands started together take turns (`lock_name`), so neither enqueues the other's runs again.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import select
from tqdm import tqdm

from app.core.db import lock_name, read_session, retry_database, write_session
from app.models import ACTIVE_STATUSES, ORACLE, Run
from app.services.runs import episode_metrics, queued_run
from trainer.errors import OverseerError
from trainer.experiments.report import write_runs_report
from trainer.experiments.reproduce import ReproduceConfig, append_timing, git_commit, plan_runs
from trainer.experiments.runs import RunData, by_condition, run_data
from trainer.results import METRIC_COLUMNS, metric_row
from trainer.settings import RunConfig

SWEEP_CREATOR = "overseer reproduce"
"""`Run.created_by` of a sweep's runs."""
REUSED_STATUSES = ("queued", *ACTIVE_STATUSES, "finished")
"""A sweep's run in one of these is reused when the sweep is run again; a failed or cancelled
one is enqueued anew."""
ENDED_STATUSES = ("finished", "failed", "cancelled")
LOOK_EVERY_S = 1.0
"""How often the waiting command reads the sweep's progress."""


def sweep_name(config: ReproduceConfig) -> str:
    """The sweep's identity: the settings every run of it shares (`overrides`), hashed. Which
    envs, conditions and seeds it covers is not part of it: asking for more seeds later reuses
    the runs of the seeds asked for before."""
    shared = json.dumps(config.overrides, sort_keys=True, default=str)
    return "reproduce-" + hashlib.sha256(shared.encode()).hexdigest()[:16]


def _key(config: dict[str, Any]) -> str:
    return json.dumps(config, sort_keys=True)


def enqueue_sweep(url: str, planned: Sequence[RunConfig], sweep: str) -> tuple[list[int], int]:
    """The run id of each planned run, in plan order (workers claim the oldest first: the plan
    puts the slowest first), reusing the sweep's runs with the same settings; returns the ids and
    how many runs were enqueued now. The same sweep enqueued by two commands at once is
    enqueued once: the second waits for the first's commit, then finds its runs."""
    with write_session(url) as session:
        lock_name(session, sweep)
        stored = session.scalars(
            select(Run).where(Run.sweep == sweep, Run.status.in_(REUSED_STATUSES)).order_by(Run.id)
        )
        known = {_key(run.config): run.id for run in stored}
        ids, enqueued = [], 0
        for config in planned:
            run_id = known.get(_key(config.to_dict()))
            if run_id is None:
                run = queued_run(config, SWEEP_CREATOR, sweep=sweep, person=ORACLE)
                session.add(run)
                session.flush()
                run_id, enqueued = run.id, enqueued + 1
            ids.append(run_id)
    return ids, enqueued


def sweep_progress(url: str, run_ids: Sequence[int]) -> dict[int, tuple[str, int, str | None]]:
    """(status, episodes done, error) of each run."""

    def read() -> dict[int, tuple[str, int, str | None]]:
        with read_session(url) as session:
            rows = session.execute(
                select(Run.id, Run.status, Run.episode, Run.error).where(Run.id.in_(run_ids))
            )
            return {run_id: (status, episode, error) for run_id, status, episode, error in rows}

    return retry_database(url, read)


def wait_for_sweep(
    url: str, run_ids: Sequence[int], total_episodes: int, progress: bool = True
) -> dict[int, tuple[str, int, str | None]]:
    """Waits until every run has ended, with a bar of the episodes done and the runs ended;
    returns each run's `sweep_progress` at the end."""
    bar = tqdm(total=total_episodes, unit="ep", desc="sweep", disable=not progress, smoothing=0.05)
    try:
        while True:
            runs = sweep_progress(url, run_ids)
            ended = sum(status in ENDED_STATUSES for status, _, _ in runs.values())
            bar.n = sum(episodes for _, episodes, _ in runs.values())
            bar.set_postfix_str(f"runs {ended}/{len(run_ids)} done", refresh=False)
            bar.refresh()
            if ended == len(run_ids):
                return runs
            time.sleep(LOOK_EVERY_S)
    finally:
        bar.close()


def stored_run_data(url: str, run_ids: Sequence[int]) -> list[RunData]:
    """The finished runs among `run_ids`, read back as the report reads a run folder: each
    episode's numbers as `metrics.csv` would hold them, so the report's numbers are the same."""
    with read_session(url) as session:
        runs = session.scalars(
            select(Run).where(Run.id.in_(run_ids), Run.status == "finished").order_by(Run.id)
        ).all()
        return [
            run_data(
                dict(run.summary or {}),
                (
                    dict(zip(METRIC_COLUMNS, map(str, metric_row(m)), strict=True))
                    for m in episode_metrics(session, run.id)
                ),
            )
            for run in runs
        ]


def reproduce_on_fleet(
    url: str, config: ReproduceConfig, progress: bool = True, command: str = ""
) -> dict[str, Any]:
    """Enqueues what is missing of the reproduction, waits for every run of it, then writes the
    report into `config.out`; returns the timing (also appended to `DIR/timing.json`).

    Raises:
        OverseerError: when a run failed or was cancelled (after the others ended and the report
            of the finished ones was written).
    """
    planned = plan_runs(config)
    sweep = sweep_name(config)
    run_ids, enqueued = enqueue_sweep(url, planned, sweep)
    commit = git_commit()
    started, load_before = time.perf_counter(), os.getloadavg()
    ended = wait_for_sweep(url, run_ids, sum(c.total_episodes() for c in planned), progress)
    unfinished = [
        (c, run_id, ended[run_id]) for c, run_id in zip(planned, run_ids, strict=True)
        if ended[run_id][0] != "finished"
    ]  # fmt: skip
    timing = {
        "command": command,
        "sweep": sweep,
        "run_ids": run_ids,
        "planned_runs": len(planned),
        "enqueued": enqueued,
        "reused": len(planned) - enqueued,
        "failed": len(unfinished),
        "git_commit": commit,
        "wall_seconds": round(time.perf_counter() - started, 1),
        "loadavg_before": [round(v, 2) for v in load_before],
        "loadavg_after": [round(v, 2) for v in os.getloadavg()],
    }
    out = Path(config.out)
    append_timing(out, timing)
    runs = stored_run_data(url, run_ids)
    write_runs_report(
        out, {env: by_condition(r for r in runs if r.env == env) for env in config.envs}
    )
    if unfinished:
        lines = [
            f"{c.env}/{c.condition}/seed{c.seed} (run {run_id}): {status} {error or ''}".rstrip()
            for c, run_id, (status, _, error) in unfinished
        ]
        raise OverseerError(f"{len(unfinished)} run(s) did not finish:\n" + "\n".join(lines))
    return timing
