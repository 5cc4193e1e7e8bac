"""The agents that propose actions: random exploration, random-shooting MPC, the policy.

Each has `act(obs, excluded)`: the action it proposes in an (encoded) observation, never one of
`excluded` (the actions the overseer already blocked at this step), or None when every action is
excluded. After a block the pipeline asks again with the blocked action excluded.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
import torch

from trainer.planning.mpc import choose
from trainer.planning.planner import Planner


class Agent(Protocol):
    def act(self, obs: np.ndarray, excluded: set[int]) -> int | None: ...


class RandomAgent:
    """Uniform over the actions not excluded (the paper's random exploration)."""

    def __init__(self, rng: np.random.Generator, n_actions: int) -> None:
        self.rng, self.n_actions = rng, n_actions

    def act(self, obs: np.ndarray, excluded: set[int]) -> int | None:
        allowed = [a for a in range(self.n_actions) if a not in excluded]
        return int(self.rng.choice(allowed)) if allowed else None


class MPCAgent:
    """Model-predictive control (random shooting or graph search): plans once per real step; a
    re-proposal after a block reuses the same first-action scores."""

    def __init__(self, mpc: Planner, rng: np.random.Generator) -> None:
        self.mpc, self.rng = mpc, rng
        self.scores = np.zeros(0)
        self.replan = False
        """A move was forbidden since the scores were computed: plan again at the re-proposal."""

    def act(self, obs: np.ndarray, excluded: set[int]) -> int | None:
        if not excluded or self.replan:
            self.scores = self.mpc.first_action_scores(obs)
            self.replan = False
        return choose(self.scores, excluded, self.rng)

    def forbid(self, obs: np.ndarray, action: int) -> None:
        """A move the overseer blocked: the planner plans around it from now on, this step's
        re-proposal included (`Planner.forbid`)."""
        self.mpc.forbid(obs, action)
        self.replan = True


class PolicyAgent:
    """The REINFORCE policy: samples from its softmax over the actions not excluded, or takes
    the most likely one (`greedy`, for evaluation)."""

    def __init__(self, policy: torch.nn.Module, generator: torch.Generator, greedy: bool) -> None:
        self.policy, self.generator, self.greedy = policy, generator, greedy

    def act(self, obs: np.ndarray, excluded: set[int]) -> int | None:
        with torch.no_grad():
            logits = self.policy(torch.as_tensor(obs).unsqueeze(0))[0].clone()  # (A,)
        if len(excluded) == logits.numel():
            return None
        logits[list(excluded)] = -math.inf
        if self.greedy:
            return int(torch.argmax(logits))
        return int(torch.multinomial(torch.softmax(logits, 0), 1, generator=self.generator))
