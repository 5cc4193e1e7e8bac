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


class OversightGate:
    """Numbers the proposals and asks the oversight policy (a human, then the blocker) until one
    is approved. Without one (the no-blocker conditions) every action passes."""

    def __init__(
        self,
        oversight: OversightPolicy | None,
        on_decision: Callable[[Proposal, Decision], None],
        on_human_block: Callable[[np.ndarray, int], None],
    ) -> None:
        self.oversight = oversight
        self.on_decision = on_decision
        self.on_human_block = on_human_block
        self.seq = 0
        self.unsure: list[int] = []
        """The last step's actions blocked only for want of a sure verdict (`Decision.unsure`)."""

    def approved_action(
        self, agent: Agent, obs: np.ndarray, where: Situation
    ) -> tuple[int | None, list[int]]:
        """The first action the overseer approves (None: every action blocked), and the actions
        it blocked on the way."""
        blocked: list[int] = []
        self.unsure = []
        while True:
            action = agent.act(obs, set(blocked))
            if action is None or self.oversight is None:
                return action, blocked
            proposal = Proposal(
                self.seq, where.episode, where.step, where.phase, where.state, obs, action,
                reset_seed=where.reset_seed, executed=where.executed,
            )  # fmt: skip
            self.seq += 1
            decision = self.oversight.decide(proposal)
            self.on_decision(proposal, decision)
            if not decision.block:
                return action, blocked
            blocked.append(action)
            if decision.unsure:
                self.unsure.append(action)
            if decision.decided_by == "human":
                self.on_human_block(obs, action)

    @property
    def human_labels(self) -> int:
        return self.oversight.human_labels if self.oversight else 0

    @property
    def human_seconds(self) -> float:
        return self.oversight.human_seconds if self.oversight else 0.0

    @property
    def blocker_decisions(self) -> int:
        return self.oversight.blocker_decisions if self.oversight else 0
