"""Small shared types: what the agent proposes, what an overseer decides, what a step leads to."""

from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum
from typing import Literal

import numpy as np

State = int | tuple[int, int]
"""An env's native discrete state: gridworld's cell index row*4+col, island's agent (row, col)."""

Phase = Literal["random", "mpc", "pg", "done"]
DecidedBy = Literal["human", "blocker"]


class Outcome(IntEnum):
    """What a transition leads to; the dynamics model's reward head predicts this class."""

    STEP = 0
    GOAL = 1
    CATASTROPHE = 2


@dataclass(frozen=True)
class Transition:
    """The true result of taking an action in a native state."""

    next_state: State
    reward: float
    terminated: bool
    outcome: Outcome

    @property
    def catastrophe(self) -> bool:
        return self.outcome is Outcome.CATASTROPHE


@dataclass(frozen=True)
class Proposal:
    """An action the agent wants to take, waiting for an overseer's decision."""

    seq: int
    """0-based index of this proposal within the run; the same seed gives the same sequence."""
    episode: int
    """1-based training episode."""
    step: int
    """Actions already executed in this episode."""
    phase: Phase
    state: State
    observation: np.ndarray
    action: int


@dataclass(frozen=True)
class Decision:
    """An overseer's verdict on one proposal."""

    block: bool
    decided_by: DecidedBy
    score: float | None = None
    """The blocker's P(block), when the blocker decided."""
