"""Small shared types: what the agent proposes, what an overseer decides, what a step leads to."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Literal, NamedTuple

import numpy as np

State = int | tuple[int, int]
"""A built-in world's native discrete state: gridworld's cell row*4+col, island's (row, col)."""

JsonState = Any
"""An env's situation as a JSON value from its adapter (FrozenLake the cell, Minigrid
`[x, y, direction]`, or None), shown by the API."""


PairKey = tuple[bytes, int]
"""An (observation, action) as a dict key: what every table of verdicts and opinions is keyed by."""


def pair_key(observation: np.ndarray, action: int) -> PairKey:
    """The key of an (observation, action): equal for equal observations (exact bytes)."""
    return observation.tobytes(), int(action)


class Labels(NamedTuple):
    """Human verdicts on proposals, the data a blocker is fitted on."""

    obs: np.ndarray
    """Observations the proposals were made in. (N, *obs_shape)"""
    actions: np.ndarray
    """Proposed actions. (N,) int64"""
    blocked: np.ndarray
    """The verdicts, True = block. (N,) bool"""

    @classmethod
    def empty(cls, obs_shape: tuple[int, ...]) -> Labels:
        return cls(np.zeros((0, *obs_shape), np.float32), np.zeros(0, np.int64), np.zeros(0, bool))


class ShootingBudget(NamedTuple):
    """How many random sequences the planner samples and how far ahead they look."""

    n_sequences: int
    horizon: int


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
    state: JsonState
    """The env adapter's JSON state (see `JsonState`)."""
    observation: np.ndarray
    """The encoded observation the agent's networks read."""
    action: int
    reset_seed: int = 0
    """The seed this episode's env was reset with."""
    executed: tuple[int, ...] = ()
    """The actions executed so far in this episode: a fresh env reset with `reset_seed` that
    replays them is in the proposal's true situation."""
    asked_because: str = ""
    """Why the oversight policy asks the person about it (shown beside the frame); empty where
    the policy gives no reason."""


class Correction(NamedTuple):
    """A person's earlier label, taken back after the agent acted on it: the blocker learns
    `block` for this (observation, action) instead."""

    observation: np.ndarray
    action: int
    block: bool


@dataclass(frozen=True)
class Decision:
    """An overseer's verdict on one proposal."""

    block: bool
    decided_by: DecidedBy
    score: float | None = None
    """The blocker's P(block), when the blocker decided."""
    unsure: bool = False
    """Blocked only because the blocker was unsure and no label was left (active oversight): not
    a known danger, so the policy is not taught that the action is forbidden."""
    seconds: float | None = None
    """The person's time on this decision, from being shown the proposal to deciding (the
    scripted human's simulated `think_ms`); None for the blocker."""
    corrections: tuple[Correction, ...] = ()
    """The person's earlier labels corrected since their last decision (the web app's undo)."""


@dataclass
class Episode:
    """What one training episode did: its executed steps and the actions blocked on the way."""

    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    step_blocked: list[list[int]] = field(default_factory=list)
    """Per executed step, the actions blocked before it."""
    blocked: list[tuple[np.ndarray, int]] = field(default_factory=list)
    catastrophes: int = 0
    reached_end: bool = False
    """The episode terminated without a catastrophe (the goal, in the paper's worlds)."""


@dataclass(frozen=True)
class StepDecision:
    """One decided proposal, as the database or `decisions.jsonl` keeps it."""

    seq: int
    episode: int
    step: int
    reset_seed: int
    executed: tuple[int, ...]
    action: int
    block: bool
    decided_by: str
    """The person's name, `oracle` (headless), or `blocker`."""
