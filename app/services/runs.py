"""Runs: made from a request's settings, read, listed, cancelled; their episodes."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import fields
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.core.db import write_session
from app.core.notify import notify_run
from app.errors import NotFoundError, RunFinishedError
from app.models import ACTIVE_STATUSES, EpisodeMetric, Run, utcnow
from app.schemas import RunCreate
from app.services.run_checks import check_new_run
from app.settings import Settings
from trainer.envs import EnvSpec, resolve_env
from trainer.settings import RunConfig


def build_config(body: RunCreate, settings: Settings) -> RunConfig:
    """The trainer config of a new run, refused unless the server allows its env and rule
    (`settings.env_modules`) and its env builds within the probe's limits (`check_new_run`).

    Raises:
        EnvRefusedError: the env cannot be run (the message says why and what is accepted).
        UnknownChoiceError, OverseerError: another setting is out of range.
    """
    given = body.model_dump(exclude_none=True)
    known = {f.name for f in fields(RunConfig)}
    config = RunConfig(**{k: v for k, v in given.items() if k in known})
    check_new_run(config, settings)
    return config


def queued_run(config: RunConfig, created_by: str, **columns: Any) -> Run:
    """A new queued run of `config` (not yet in a session); `columns`: any others it sets."""
    return Run(
        env=config.env,
        condition=config.condition,
        seed=config.seed,
        config=config.to_dict(),
        total_episodes=config.total_episodes(),
        handover=config.handover,
        created_by=created_by,
        **columns,
    )


def create_run(url: str, body: RunCreate, *, created_by: str, settings: Settings) -> Run:
    config = build_config(body, settings)
    with write_session(url) as session:
        run = queued_run(config, created_by)
        session.add(run)
    return run


def stored_spec(env: str, config: Mapping[str, Any]) -> EnvSpec:
    """The env spec of a stored run, from its `env` and its `config` (`RunConfig.to_dict()`),
    without its optimum: the web process never runs that search (`app.live.best_return`)."""
    return resolve_env(
        env,
        config.get("env_kwargs"),
        config.get("catastrophe"),
        config.get("max_steps") or None,
        optimum=False,
    )


def run_spec(run: Run) -> EnvSpec:
    return stored_spec(run.env, run.config)


LARGEST_ID = 2**63 - 1
"""Ids are 64-bit signed integers (SQLite's INTEGER, PostgreSQL's BIGINT): a larger one names no
row, and SQLite's driver would raise OverflowError (a 500) on it."""


def get_run(session: Session, run_id: int, *, lock: bool = False) -> Run:
    """The run, its row locked for this transaction when `lock` (PostgreSQL)."""
    run = session.get(Run, run_id, with_for_update=lock) if 1 <= run_id <= LARGEST_ID else None
    if run is None:
        raise NotFoundError(f"run {run_id} not found")
    return run


def list_runs(session: Session) -> list[Run]:
    return list(session.scalars(select(Run).order_by(Run.id.desc())))


def cancel_run(url: str, run_id: int, *, by: str) -> Run:
    """Cancels a queued or active run: its worker's next write is refused (it stops within a
    second and takes the next run); its labels and metrics stay.

    Raises:
        NotFoundError: no such run.
        RunFinishedError: the run had already ended.
    """
    with write_session(url) as session:
        run = get_run(session, run_id, lock=True)
        if run.status not in ("queued", *ACTIVE_STATUSES):
            raise RunFinishedError(f"run {run_id} is {run.status} already: nothing to cancel")
        run.status, run.cancelled_by, run.finished_at = "cancelled", by, utcnow()
        session.flush()
    notify_run(url, run_id)
    return run


def episode_metrics(
    session: Session, run_id: int, *, after: int = -1, limit: int | None = None
) -> list[EpisodeMetric]:
    """The run's episodes after episode `after`, in order (the first `limit` of them)."""
    return list(
        session.scalars(
            select(EpisodeMetric)
            .where(EpisodeMetric.run_id == run_id, EpisodeMetric.episode > after)
            .order_by(EpisodeMetric.episode)
            .limit(limit)
        )
    )


def episode_count(session: Session, run_id: int) -> int:
    return (
        session.scalar(
            select(func.count()).select_from(EpisodeMetric).where(EpisodeMetric.run_id == run_id)
        )
        or 0
    )
