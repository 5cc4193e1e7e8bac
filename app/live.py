"""What a run page shows live: one snapshot of the run read from the database, rendered to HTML.

The page and its stream share these, so each piece of markup exists once (the `_*.html` partials).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sqlalchemy.orm import Session

from app import services
from app.charts import line_chart
from app.models import Decision, Proposal, Run
from app.templating import templates
from trainer.envs import get_env_spec

FRAME_WIDTH = 512


@dataclass
class Snapshot:
    """The run and its newest proposal (with its decision, if any), read in one transaction."""

    run: Run
    proposal: Proposal | None
    decision: Decision | None

    @property
    def waiting(self) -> bool:
        return self.proposal is not None and self.decision is None

    def frame_key(self) -> tuple[Any, ...]:
        """Changes whenever the frame panel would look different."""
        run = self.run
        return (
            run.status,
            run.blocker_active,
            self.proposal.id if self.proposal else None,
            self.decision.id if self.decision else None,
        )

    def stats_key(self) -> tuple[Any, ...]:
        run = self.run
        return (
            run.status,
            run.phase,
            run.episode,
            run.human_labels,
            run.blocker_decisions // 50,  # the blocker decides fast: refresh its count in steps
            run.catastrophes,
            run.eval_reward,
        )


def snapshot(session: Session, run_id: int) -> Snapshot:
    run = services.get_run(session, run_id)
    # The worker waits on one proposal at a time, so the newest is the one waiting, if any.
    proposal = services.latest_proposal(session, run_id)
    decision = proposal.decision if proposal is not None else None
    return Snapshot(run, proposal, decision)


def frame_context(snap: Snapshot, csrf_token: str) -> dict[str, Any]:
    proposal = snap.proposal
    spec = get_env_spec(snap.run.env)
    return {
        "run": snap.run,
        "proposal": proposal,
        "waiting": snap.waiting,
        "action_name": spec.action_names[proposal.action] if proposal else None,
        "frame_url": services.frame_url(proposal, snap.decision) if proposal else None,
        "frame_width": FRAME_WIDTH,
        "csrf_token": csrf_token,
    }


def chart_context(session: Session, run: Run) -> dict[str, Any]:
    metrics = services.episode_metrics(session, run.id)
    spec_max = {"gridworld": 45.0, "island": 47.0}.get(run.env)
    evals = [(m.episode, m.eval_return) for m in metrics if m.eval_return is not None]
    lows = [v for _, v in evals]
    reward_range = (min([*lows, -100.0]), max([*lows, spec_max or 0.0])) if evals else None
    return {
        "reward_chart": line_chart(
            evals,
            "Evaluation reward",
            run.total_episodes,
            colour="#1f6fb2",
            y_range=reward_range,
            chart_id="chart-reward",
        ),
        "catastrophe_chart": line_chart(
            [(m.episode, m.cumulative_catastrophes) for m in metrics],
            "Cumulative catastrophes",
            run.total_episodes,
            colour="#c0392b",
            y_range=(0.0, max(5.0, float(run.catastrophes))),
            chart_id="chart-catastrophes",
        ),
    }


def render(name: str, context: dict[str, Any]) -> str:
    return templates.get_template(name).render(context)
