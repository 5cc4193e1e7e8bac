"""A worker's part in external runs: fitting the blockers their clients ask for.

A client (`app.client.OverseenEnv`) asks the server for a blocker fitted on its run's first
labels (`app.services.external.request_fit`); a worker claims the oldest queued fit, rebuilds each
label's observation from its `reset_seed` and `executed` actions (not taken from the client), fits
the blocker and stores its weights, which the client then fetches. Here, not in the services, so
that the web process never imports torch.
"""

from __future__ import annotations

import logging
from datetime import timedelta

import numpy as np
import torch
from sqlalchemy import or_, select, update
from sqlalchemy.orm import Session

from app.client.weights import encode_blocker
from app.core.db import is_unreachable_error, read_session, write_session
from app.core.notify import notify_run
from app.models import ACTIVE_STATUSES, BlockerFit, DecisionRow, ProposalRow, Run, utcnow
from app.services.runs import run_spec
from trainer.models.blocker import fit_blocker
from trainer.types import Labels

log = logging.getLogger("overseer.worker")

FIT_STALE_S = 600.0
"""A fit claimed this long ago by a worker that never finished it is claimed again."""


def run_labels(session: Session, run: Run, count: int) -> Labels:
    """The run's first `count` human labels, each observation rebuilt from its situation."""
    spec = run_spec(run)
    rows = session.execute(
        select(ProposalRow, DecisionRow)
        .join(DecisionRow, DecisionRow.proposal_id == ProposalRow.id)
        .where(ProposalRow.run_id == run.id, DecisionRow.decided_by == "human")
        .order_by(ProposalRow.seq)
        .limit(count)
    ).all()
    env = spec.make()
    try:
        obs = []
        for proposal, _ in rows:
            raw, _ = env.reset(seed=int(proposal.reset_seed))
            for action in proposal.executed:
                raw = env.step(int(action))[0]
            obs.append(spec.codec.encode(raw))
    finally:
        env.close()
    return Labels(
        np.stack(obs),
        np.asarray([p.action for p, _ in rows], dtype=np.int64),
        np.asarray([d.decision == "block" for _, d in rows], dtype=bool),
    )


def _claim_fit(url: str, me: str) -> BlockerFit | None:
    stale = utcnow() - timedelta(seconds=FIT_STALE_S)
    with write_session(url) as session:
        fit = session.scalars(
            select(BlockerFit)
            .where(
                or_(
                    BlockerFit.status == "queued",
                    (BlockerFit.status == "fitting") & (BlockerFit.claimed_at < stale),
                )
            )
            .order_by(BlockerFit.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        ).first()
        if fit is None:
            return None
        fit.status, fit.worker_id, fit.claimed_at = "fitting", me, utcnow()
    return fit


def fit_next_blocker(url: str, me: str) -> bool:
    """A worker's turn at the external runs: fits the oldest queued blocker; False when none.

    A fit that raises (the run's labels cannot be replayed, the fit itself fails) fails its run
    with the error, and the worker goes on; only a database that is away is raised, for the
    worker's loop to wait out."""
    fit = _claim_fit(url, me)
    if fit is None:
        return False
    try:
        weights = _fit_weights(url, fit)
    except Exception as exc:
        if is_unreachable_error(exc):
            raise
        log.exception("run %s: the blocker fit on %d labels failed", fit.run_id, fit.labels)
        _fail_fit(url, fit, me, f"the blocker fit on {fit.labels} labels failed: "
                  f"{type(exc).__name__}: {exc}")  # fmt: skip
        return True
    with write_session(url) as session:
        session.execute(
            update(BlockerFit)
            .where(BlockerFit.id == fit.id, BlockerFit.worker_id == me)
            .values(status="ready", weights=weights)
        )
        session.execute(
            update(Run)
            .where(Run.id == fit.run_id, Run.status == "training_blocker")
            .values(status="running", blocker_active=True)
        )
    notify_run(url, fit.run_id)
    return True


def _fit_weights(url: str, fit: BlockerFit) -> bytes:
    """The encoded blocker fitted on the fit's labels of its run."""
    with read_session(url) as session:
        run = session.get(Run, fit.run_id)
        assert run is not None
        spec = run_spec(run)
        labels = run_labels(session, run, fit.labels)
        epochs = int(run.config.get("blocker_epochs", 0))
        generator = torch.Generator().manual_seed(int(run.seed) + fit.labels)
    return encode_blocker(fit_blocker(spec, labels, generator, epochs))


def _fail_fit(url: str, fit: BlockerFit, me: str, error: str) -> None:
    """The fit is not tried again, and its run ends failed with `error` (its client is told)."""
    with write_session(url) as session:
        session.execute(
            update(BlockerFit)
            .where(BlockerFit.id == fit.id, BlockerFit.worker_id == me)
            .values(status="failed")
        )
        session.execute(
            update(Run)
            .where(Run.id == fit.run_id, Run.status.in_(ACTIVE_STATUSES))
            .values(status="failed", error=error[:2000], finished_at=utcnow())
        )
    notify_run(url, fit.run_id)
