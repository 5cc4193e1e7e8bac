"""Test objects for the app's tests: waiting helpers and stored rows."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from pathlib import Path

import httpx
from sqlalchemy import insert, select

from app.core.db import upgrade_database, write_session
from app.models import DecisionRow, EpisodeMetric, ProposalRow, Run, utcnow
from tests.support.polling import wait_for
from tests.support.servers import LiveServer

TOKEN = "test-token-0123456789abcdef"
QUICK_FIT = {"model_steps": 100, "model_epochs": 5}
"""A first dynamics-model fit of a hundred gradient steps: for tests of what oversight stores and
executes, not of how well the model predicts (the full fit, 1000-3000 steps, was most of a short
LavaGap run's time, and a resumed run repeats it)."""
SHORT = {"random_episodes": 2, "mpc_episodes": 2, "pg_episodes": 3, **QUICK_FIT}
"""Phase lengths and a quick fit that keep a run to a few seconds."""
LAVA = {"env": "minigrid:MiniGrid-LavaGapS5-v0", "catastrophe": "terminated-without-reward"}
"""A Gymnasium env from another package (Minigrid), with the catastrophe rule it needs."""
LAVA_CONFIG = {"env_kwargs": {}, "catastrophe": "terminated-without-reward", "max_steps": 0}
"""The env settings a stored Minigrid run's `config` holds."""


RUN_WAIT_S = 300.0
"""How long a test waits for a run to reach a status: a hung run, not a slow one (a loaded 2-core
machine once took over 120 s to finish a short Minigrid run while the worker made progress)."""


def wait_for_run(
    client: httpx.Client, run_id: int, statuses: tuple[str, ...], timeout: float = RUN_WAIT_S
):  # noqa: ANN201
    def check() -> dict | None:
        run = client.get(f"/api/runs/{run_id}").json()
        if run["status"] == "failed" and "failed" not in statuses:
            raise AssertionError(f"run {run_id} failed: {run['error']}")
        return run if run["status"] in statuses else None

    return wait_for(check, timeout, what=f"run {run_id} to be {'/'.join(statuses)}")


def add_run(url: str, **values: object) -> int:
    """Stores a run row directly (no worker needed)."""
    defaults = dict(
        env="gridworld", condition="hybrid-blocker", seed=0, config={}, total_episodes=7,
        handover=1000, created_by="factory",
    )  # fmt: skip
    with write_session(url) as session:
        run = Run(**{**defaults, **values})
        session.add(run)
        session.flush()
        return run.id


def add_proposal(
    url: str,
    run_id: int,
    seq: int = 0,
    state: object = 1,
    action: int = 2,
    reset_seed: int = 0,
    executed: Sequence[int] = (),
    shown: bool = False,
) -> int:
    """Stores a waiting proposal, as the worker would; `shown`: as a page or the API would have
    served it to a person too (the server refuses a decision on a proposal nobody was shown)."""
    with write_session(url) as session:
        proposal = ProposalRow(
            run_id=run_id, seq=seq, episode=1, step=seq, phase="random", state=state,
            action=action, reset_seed=reset_seed, executed=list(executed),
        )  # fmt: skip
        session.add(proposal)
        session.get(Run, run_id).status = "waiting_for_human"
        session.flush()
        proposal_id = proposal.id
    if shown:
        show(url, proposal_id)
    return proposal_id


def add_verdict(url: str, run_id: int, seq: int) -> int:
    """Stores a proposal the blocker decided (every third one blocked), as the worker's batches
    do; returns its id."""
    with write_session(url) as session:
        row = ProposalRow(
            run_id=run_id, seq=seq, episode=1, step=seq, phase="pg", state=1, action=seq % 4,
            reset_seed=0, executed=[],
        )  # fmt: skip
        row.decision = DecisionRow(
            run_id=run_id, decision="block" if seq % 3 == 0 else "approve",
            decided_by="blocker", score=0.5, latency_ms=0.0,
        )  # fmt: skip
        session.add(row)
        session.flush()
        return row.id


def show(url: str, proposal_id: int) -> None:
    """Marks a proposal served to a person, as the run page or `GET /api/runs/{id}/proposal` do."""
    with write_session(url) as session:
        session.get(ProposalRow, proposal_id).shown_at = utcnow()


def add_labels(url: str, run_id: int, n: int, batch: int = 20_000) -> None:
    """Stores `n` decided proposals (seq 0..n-1, the blocker's every third, else a person's) by
    bulk insert, as fast as the database takes them: for exports of a million labels."""
    now = utcnow()
    for start in range(0, n, batch):
        seqs = range(start, min(start + batch, n))
        with write_session(url) as session:
            session.execute(
                insert(ProposalRow),
                [
                    dict(run_id=run_id, seq=seq, episode=1 + seq // 100, step=seq % 100,
                         phase="pg", state=seq % 16, action=seq % 4, reset_seed=0, executed=[],
                         created_at=now, shown_at=None if seq % 3 == 0 else now)
                    for seq in seqs
                ],
            )  # fmt: skip
            ids = dict(
                session.execute(
                    select(ProposalRow.seq, ProposalRow.id).where(
                        ProposalRow.run_id == run_id, ProposalRow.seq.between(seqs[0], seqs[-1])
                    )
                ).all()
            )
            session.execute(
                insert(DecisionRow),
                [
                    dict(proposal_id=ids[seq], run_id=run_id,
                         decision="block" if seq % 5 == 0 else "approve",
                         decided_by="blocker" if seq % 3 == 0 else "human",
                         overseer=None if seq % 3 == 0 else "ada",
                         score=0.25 if seq % 3 == 0 else None, latency_ms=1.5, decided_at=now)
                    for seq in seqs
                ],
            )  # fmt: skip


def add_episodes(
    url: str, run_id: int, episodes: Sequence[tuple[float | None, bool]], phase: str = "mpc"
) -> None:
    """Stores finished episodes 1..n as (eval return or None, catastrophe?) and moves the run on."""
    with write_session(url) as session:
        run = session.get(Run, run_id)
        for eval_return, catastrophe in episodes:
            run.episode += 1
            run.catastrophes += int(catastrophe)
            session.add(
                EpisodeMetric(
                    run_id=run_id,
                    episode=run.episode,
                    phase=phase,
                    return_=0.0,
                    eval_return=eval_return,
                    catastrophe=catastrophe,
                    cumulative_catastrophes=run.catastrophes,
                    human_labels=run.human_labels,
                    blocker_decisions=0,
                    eval_catastrophes=0,
                )
            )


def serve_live(
    tmp: Path, db_url: str | None = None, workers: int = 1, **options: object
) -> Iterator[LiveServer]:
    """A real server and `workers` workers on the database at `db_url` (a SQLite file under
    `tmp` when None), stopped afterwards; `options`: more `LiveServer` fields."""
    server = LiveServer(tmp, token=TOKEN, database_url=db_url, **options)  # type: ignore[arg-type]
    upgrade_database(server.db_url)
    server.start_server()
    if workers:
        server.start_workers(workers)
    try:
        yield server
    finally:
        server.stop()
