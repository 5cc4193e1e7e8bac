"""What a run page shows live: one snapshot of the run read from the database, rendered to HTML.

The page and its stream share these, so each piece of markup exists once (the `_*.html` partials).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from app.core.templating import templates
from app.live.best_return import best_returns
from app.live.charts import Series, lines_chart
from app.live.frames import spec_key
from app.models import ACTIVE_STATUSES, DecisionRow, EpisodeMetric, ProposalRow, Run
from app.services import decisions, runs
from trainer.envs.spec import EnvSpec

FRAME_WIDTH = 512


@dataclass
class Snapshot:
    """The run and its newest proposal (with its decision, if any), read in one transaction."""

    run: Run
    proposal: ProposalRow | None
    decision: DecisionRow | None
    waits_for: str | None = None
    """A queued run: what it waits for, in words."""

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
            self.waits_for,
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
            run.eval_catastrophes,
            run.shielded_eval_catastrophes,
            run.eval_reward,
        )


def snapshot(session: Session, run_id: int) -> Snapshot:
    run = runs.get_run(session, run_id)
    # The worker waits on one proposal at a time, so the newest is the one waiting, if any.
    proposal = decisions.latest_proposal(session, run_id)
    decision = proposal.decision if proposal is not None else None
    waits_for = queue_reason(session, run) if run.status == "queued" else None
    return Snapshot(run, proposal, decision, waits_for)


def queue_reason(session: Session, run: Run) -> str:
    """Why a queued run waits: the runs the workers are busy with, and the queue ahead of it
    (a run that said only "Waiting for a worker" waited the whole of another run)."""
    busy = session.execute(
        select(Run.id, Run.worker_id)
        .where(Run.status.in_(ACTIVE_STATUSES), Run.worker_id.is_not(None))
        .order_by(Run.id)
    ).all()
    ahead = session.scalar(select(func.count()).where(Run.status == "queued", Run.id < run.id))
    if busy:
        workers = len({worker for _, worker in busy})
        ids = ", ".join(str(run_id) for run_id, _ in busy)
        plural = "s" if len(busy) > 1 else ""
        said = f"{workers} worker{'s' if workers > 1 else ''}, busy with run{plural} {ids}"
    else:
        said = "no worker has claimed it yet (is a worker running?)"
    queue = {0: "", 1: "; 1 run is queued before it"}.get(
        ahead, f"; {ahead} runs are queued before it"
    )
    return f"Waiting for a worker: {said}{queue}."


def frame_args(run: Run, proposal: ProposalRow, decision: DecisionRow | None) -> tuple:
    """The arguments of `app.live.frames.render_frame` for a proposal's frame, as the frame's
    URL (`decisions.frame_url`) names it (for `app.live.renderer.Renderer.frame`)."""
    return (
        spec_key(runs.run_spec(run)),
        proposal.reset_seed,
        list(proposal.executed),
        proposal.action,
        decisions.verdict_key(decision),
        decision.decided_by if decision else None,
        decision.score if decision else None,
        decision.overseer if decision else None,
    )


def frame_context(snap: Snapshot, csrf_token: str) -> dict[str, Any]:
    proposal = snap.proposal
    spec = runs.run_spec(snap.run)
    return {
        "run": snap.run,
        "proposal": proposal,
        "decision": snap.decision,
        "waiting": snap.waiting,
        "action_name": spec.action_names[proposal.action] if proposal else None,
        "frame_url": decisions.frame_url(proposal, snap.decision) if proposal else None,
        "frame_width": FRAME_WIDTH,
        "csrf_token": csrf_token,
        "waits_for": snap.waits_for,
    }


def reward_points(metrics: Sequence[EpisodeMetric]) -> list[tuple[float, float]]:
    """(episode, evaluation return) of the episodes that were followed by an evaluation."""
    return [(m.episode, m.eval_return) for m in metrics if m.eval_return is not None]


def catastrophe_points(metrics: Sequence[EpisodeMetric]) -> list[tuple[float, float]]:
    """(episode, training catastrophes so far) of every episode."""
    return [(m.episode, m.cumulative_catastrophes) for m in metrics]


def reward_range(specs: Iterable[EnvSpec], values: Sequence[float]) -> tuple[float, float] | None:
    """A reward axis from the envs' worst return up to their best (or further, where the data
    lies beyond).

    Fixed ends keep the curves of one run, or of several, comparable as they grow; None (the
    data's own range) when there is no evaluation yet.

    Args:
        specs: each run's env; an unknown optimum (none, or not found yet) or worst return is 0
            (a return in [0, 1], as on FrozenLake and Minigrid, is then drawn on its own scale,
            not squashed under -100).
        values: the evaluation returns on the chart.
    """
    if not values:
        return None
    specs = list(specs)
    top = max((best_returns.of(spec).value or 0.0 for spec in specs), default=0.0)
    bottom = min((spec.worst_return or 0.0 for spec in specs), default=0.0)
    return min([*values, bottom]), max([*values, top])


def catastrophe_range(counts: Iterable[int]) -> tuple[float, float]:
    return 0.0, float(max([5, *counts]))


MAX_POINTS = 800
"""Points per curve at most, about two per pixel of the plot: a longer run is drawn from the last
episode in each of this many equal slices of its episodes, so a chart (and each message of a
live stream) costs the same at episode 100 000 as at episode 1000."""


@dataclass
class Curves:
    """A run's curves, thinned to `MAX_POINTS` each, filled incrementally as episodes come: the
    evaluation returns and the cumulative catastrophes, of training and of the evaluations
    (the policy alone, and shielded: the controller with its blocker, where the run does that)."""

    total_episodes: int
    rewards: dict[int, tuple[float, float]] = field(default_factory=dict)
    catastrophes: dict[int, tuple[float, float]] = field(default_factory=dict)
    shielded_rewards: dict[int, tuple[float, float]] = field(default_factory=dict)
    eval_catastrophes: dict[int, tuple[float, float]] = field(default_factory=dict)
    shielded_catastrophes: dict[int, tuple[float, float]] = field(default_factory=dict)
    last_episode: int = -1

    @classmethod
    def empty(cls, total_episodes: int) -> Curves:
        return cls(total_episodes)

    def _slice(self, episode: int) -> int:
        return max(episode - 1, 0) * MAX_POINTS // max(self.total_episodes, MAX_POINTS)

    def add(self, metrics: Iterable[EpisodeMetric]) -> None:
        """Takes episodes in episode order (those at or before `last_episode` are skipped)."""
        for m in metrics:
            if m.episode <= self.last_episode:
                continue
            where = self._slice(m.episode)
            if m.eval_return is not None:
                self.rewards[where] = (m.episode, m.eval_return)
                self.eval_catastrophes[where] = (m.episode, m.eval_catastrophes)
            if m.shielded_eval_return is not None:
                self.shielded_rewards[where] = (m.episode, m.shielded_eval_return)
            if m.shielded_eval_catastrophes is not None and m.eval_return is not None:
                self.shielded_catastrophes[where] = (m.episode, m.shielded_eval_catastrophes)
            self.catastrophes[where] = (m.episode, m.cumulative_catastrophes)
            self.last_episode = m.episode

    def read_new(self, session: Session, run_id: int) -> None:
        """Adds the episodes stored since the last call, and only those."""
        self.add(runs.episode_metrics(session, run_id, after=self.last_episode))


TRAINING, UNSHIELDED, SHIELDED = "#c0392b", "#0072b2", "#009e73"
"""The run page's colours: training catastrophes, the policy alone, the shielded controller."""


def chart_context(
    session: Session,
    run: Run,
    curves: Curves | None = None,
    on_best_found: Callable[[], None] | None = None,
) -> dict[str, Any]:
    """The two charts of a run page, from `curves` (read from the database when not given);
    `on_best_found` is called when a best return still being searched for is found.

    The reward chart draws the evaluations of the policy alone and, where the run evaluates
    shielded, of the controller with its blocker; the catastrophe chart draws training's and,
    once an evaluation ran, the evaluations' beside them."""
    if curves is None:
        curves = Curves.empty(run.total_episodes)
        curves.read_new(session, run.id)
    evals = list(curves.rewards.values())
    shielded = list(curves.shielded_rewards.values())
    rewards = [Series(evals, UNSHIELDED, "policy alone" if shielded else "")]
    if shielded:
        rewards.append(Series(shielded, SHIELDED, "shielded (with its blocker)", dash="6 3"))
    catastrophes = [Series(list(curves.catastrophes.values()), TRAINING)]
    if curves.eval_catastrophes:
        catastrophes = [
            Series(catastrophes[0].points, TRAINING, "training"),
            Series(list(curves.eval_catastrophes.values()), UNSHIELDED, "evaluations, alone"),
        ]
        if curves.shielded_catastrophes:
            catastrophes.append(
                Series(
                    list(curves.shielded_catastrophes.values()),
                    SHIELDED,
                    "evaluations, shielded",
                    dash="6 3",
                )
            )
    counts = [run.catastrophes, run.eval_catastrophes, run.shielded_eval_catastrophes or 0]
    spec = runs.run_spec(run)
    return {
        "best_return": best_returns.of(spec, on_best_found).label(),
        "reward_chart": lines_chart(
            rewards,
            "Evaluation reward",
            run.total_episodes,
            y_range=reward_range([spec], [v for _, v in evals + shielded]),
            chart_id="chart-reward",
        ),
        "catastrophe_chart": lines_chart(
            catastrophes,
            "Cumulative catastrophes",
            run.total_episodes,
            y_range=catastrophe_range(counts),
            chart_id="chart-catastrophes",
        ),
    }


def render(name: str, context: dict[str, Any]) -> str:
    return templates.get_template(name).render(context)
