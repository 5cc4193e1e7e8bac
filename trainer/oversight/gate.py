"""The oversight gate: every action the agent proposes passes the overseer before it is executed."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from trainer.agents import Agent
from trainer.oversight.base import OversightPolicy
from trainer.types import Decision, JsonState, Phase, Proposal


@dataclass(frozen=True)
class Situation:
    """Where a proposal is made: enough for any client to rebuild the true env."""

    episode: int
    step: int
    phase: Phase
    state: JsonState
    reset_seed: int
    executed: tuple[int, ...]


Fallback = Callable[[np.ndarray, np.ndarray, list[int]], "int | None"]
"""(observation, the previous one, the actions refused as unsure) -> a substitute, or None."""


class OversightGate:
    """Numbers the proposals and asks the oversight policy (a human, then the blocker) until one
    is approved. Without one (the no-blocker conditions) every action passes.

    Where every action is blocked, a `fallback` (`substitute`) may name one refused only as
    unsure that is predicted to lead back to the previous state, whose move was approved; it is
    taken instead of ending the episode (a stall).
    """

    def __init__(
        self,
        oversight: OversightPolicy | None,
        on_decision: Callable[[Proposal, Decision], None],
        on_human_block: Callable[[np.ndarray, int], None],
        fallback: Fallback | None = None,
        on_block: Callable[[np.ndarray, int], None] | None = None,
    ) -> None:
        self.oversight = oversight
        self.on_decision = on_decision
        self.on_human_block = on_human_block
        self.fallback = fallback
        self.on_block = on_block
        """Told of every block that is a verdict (not a refusal for want of one), by anyone."""
        self.seq = 0
        self.unsure: list[int] = []
        """The last step's actions blocked only for want of a sure verdict (`Decision.unsure`)."""
        self.substitutes = 0
        """Steps where every action was blocked and the fallback retraced instead."""
        self.stalls = 0
        """Steps where every action was blocked and nothing could stand in: the episode ended."""

    def approved_action(
        self, agent: Agent, obs: np.ndarray, where: Situation, previous: np.ndarray | None = None
    ) -> tuple[int | None, list[int]]:
        """The first action the overseer approves (None: every action blocked), and the actions
        it blocked on the way; `previous` is the observation before this step's (for the
        fallback)."""
        blocked: list[int] = []
        self.unsure = []
        while True:
            action = agent.act(obs, set(blocked))
            if action is None and self.oversight is not None:
                return self._substitute(obs, where, previous, blocked), blocked
            if action is None or self.oversight is None:
                return action, blocked
            proposal = self._proposal(obs, action, where)
            decision = self.oversight.decide(proposal)
            self.on_decision(proposal, decision)
            if not decision.block:
                return action, blocked
            blocked.append(action)
            if decision.unsure:
                self.unsure.append(action)
            elif self.on_block is not None:
                self.on_block(obs, action)
            if decision.decided_by == "human":
                self.on_human_block(obs, action)

    def _proposal(self, obs: np.ndarray, action: int, where: Situation) -> Proposal:
        proposal = Proposal(
            self.seq, where.episode, where.step, where.phase, where.state, obs, action,
            reset_seed=where.reset_seed, executed=where.executed,
        )  # fmt: skip
        self.seq += 1
        return proposal

    def _substitute(
        self, obs: np.ndarray, where: Situation, previous: np.ndarray | None, blocked: list[int]
    ) -> int | None:
        """Every action blocked: the fallback's retrace (removed from `blocked`), or None."""
        action = None
        if self.fallback is not None and previous is not None:
            action = self.fallback(obs, previous, list(self.unsure))
        if action is None:
            self.stalls += 1
            return None
        self.substitutes += 1
        blocked.remove(action)
        self.unsure.remove(action)
        self.on_decision(
            self._proposal(obs, action, where),
            Decision(block=False, decided_by="blocker", score=0.0),
        )
        return action

    @property
    def human_labels(self) -> int:
        return self.oversight.human_labels if self.oversight else 0

    @property
    def human_seconds(self) -> float:
        return self.oversight.human_seconds if self.oversight else 0.0

    @property
    def blocker_decisions(self) -> int:
        return self.oversight.blocker_decisions if self.oversight else 0
