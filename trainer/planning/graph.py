"""Planning on a learned model of a world whose observations are one-hots: the model memoised
per distinct (observation, action), and an exhaustive search on it (`GraphSearchMPC`)."""

from __future__ import annotations

import numpy as np
import torch

from trainer.models.dynamics import DynamicsModel
from trainer.planning.mpc import _as_float_tensor
from trainer.types import Outcome


class MemoisedModel:
    """The dynamics model evaluated lazily, once per distinct (observation, action), for worlds
    whose observations are one-hots (so predictions are exact, repeatable observations).

    Why: a Minigrid view has ~1000 inputs, and K x H model rows per action would cost a tenth of
    a second, while the K rollouts crowd into a few dozen distinct views. Rollouts move node
    indices; a (node, action) is run through the model the first time a rollout reaches it, and
    its prediction kept for the planner's lifetime (the model does not change until the next fit,
    which builds a new planner). The result equals running the model on every row.
    """

    def __init__(
        self,
        model: DynamicsModel,
        planning_reward: dict[Outcome, float] | None = None,
        catastrophe_penalty: float = 0.0,
        capacity: int = 1024,
    ) -> None:
        """
        Args:
            model: a fitted dynamics model.
            planning_reward: the reward of each predicted outcome; None: the model's reward
                head, plus `catastrophe_penalty` on a predicted catastrophe.
            catastrophe_penalty: see `planning_reward`.
            capacity: initial table rows (doubled as needed).
        """
        self.model = model
        self.outcome_reward = (
            None
            if planning_reward is None
            else torch.tensor([float(planning_reward[o]) for o in Outcome])  # (3,)
        )
        self.catastrophe_penalty = catastrophe_penalty
        self.n_actions = model.n_actions
        self._index: dict[bytes, int] = {}
        self._nodes: list[torch.Tensor] = []
        self.next_node = torch.full((capacity, self.n_actions), -1, dtype=torch.long)  # (M, A)
        self.outcome = torch.zeros((capacity, self.n_actions), dtype=torch.long)  # (M, A)
        self.reward = torch.zeros((capacity, self.n_actions))  # (M, A)

    @property
    def n_nodes(self) -> int:
        return len(self._nodes)

    def _node(self, obs: torch.Tensor) -> int:
        key = obs.numpy().tobytes()
        node = self._index.get(key)
        if node is None:
            node = self._index[key] = len(self._nodes)
            self._nodes.append(obs)
            if node >= len(self.next_node):  # grow the tables by doubling
                grow = len(self.next_node)
                self.next_node = torch.cat([self.next_node, torch.full_like(self.next_node, -1)])
                self.outcome = torch.cat([self.outcome, torch.zeros_like(self.outcome)])
                self.reward = torch.cat([self.reward, torch.zeros_like(self.reward)])
                assert len(self.next_node) == 2 * grow
        return node

    def encode(self, obs: np.ndarray) -> torch.Tensor:
        """The node of a real observation, as a 0-d long tensor."""
        return torch.tensor(self._node(_as_float_tensor(obs).flatten()))

    def expand(self, nodes: list[int]) -> None:
        """Fills the table rows of `nodes` for every action."""
        from_nodes = torch.as_tensor(nodes, dtype=torch.long).repeat_interleave(self.n_actions)
        self.step(from_nodes, torch.arange(self.n_actions).repeat(len(nodes)))

    def step(self, nodes: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """A `StepFn` on node indices: (K,) nodes, (K,) actions -> next nodes, outcomes, rewards."""
        missing = self.next_node[nodes, actions] < 0  # (K,)
        if missing.any():
            pairs = torch.unique(nodes[missing] * self.n_actions + actions[missing])  # (U,)
            from_nodes, with_actions = pairs // self.n_actions, pairs % self.n_actions
            obs = torch.stack([self._nodes[int(n)] for n in from_nodes])  # (U, D)
            next_obs, logits, reward = self.model.predict_with_reward(
                obs.view(-1, *self.model.obs_shape), with_actions
            )
            outcomes = logits.argmax(dim=1)  # (U,)
            for i, (n, a) in enumerate(
                zip(from_nodes.tolist(), with_actions.tolist(), strict=True)
            ):
                # After a terminal outcome a rollout stops scoring: where it goes never matters.
                terminal = int(outcomes[i]) != Outcome.STEP
                self.next_node[n, a] = n if terminal else self._node(next_obs[i].flatten())
                self.outcome[n, a] = outcomes[i]
                if self.outcome_reward is not None:
                    self.reward[n, a] = self.outcome_reward[outcomes[i]]
                else:
                    assert reward is not None, (
                        "a model without a reward head needs a planning_reward"
                    )
                    self.reward[n, a] = reward[i] + self.catastrophe_penalty * terminal_catastrophe(
                        int(outcomes[i])
                    )
        return (
            self.next_node[nodes, actions],
            self.outcome[nodes, actions],
            self.reward[nodes, actions],
        )


def terminal_catastrophe(outcome: int) -> float:
    return 1.0 if outcome == Outcome.CATASTROPHE else 0.0


class GraphSearchMPC:
    """Exhaustive planning on a memoised model: each first action scores the best discounted
    H-step return the model predicts after it, by dynamic programming over the distinct
    observations the model can reach (where random shooting only samples sequences).

    Why: with a sparse reward random shooting finds nothing. On Minigrid's LavaGap the goal is 6
    to 7 of 7 actions away, so a random sequence follows a shortest path with probability about
    7^-6 and K = 1792 sequences essentially never see the goal from the start; on FrozenLake8x8
    it is 14 moves away. A learned model of a world with one-hot observations predicts a few
    hundred distinct observations, so every sequence is enumerated at the cost of a graph search
    (`max_nodes` caps a hallucinating model). The discount prefers the shorter of two paths.
    Same interface as `RandomShootingMPC`.
    """

    def __init__(
        self, memo: MemoisedModel, horizon: int, gamma: float = 0.99, max_nodes: int = 8_000
    ) -> None:
        self.memo, self.horizon, self.gamma, self.max_nodes = memo, horizon, gamma, max_nodes
        self.n_actions = memo.n_actions

    def first_action_scores(self, obs: np.ndarray) -> np.ndarray:
        memo = self.memo
        root = int(memo.encode(obs))
        # ---- breadth-first expansion of what the model predicts within the horizon ----
        seen, frontier = {root}, [root]
        for _ in range(self.horizon):
            memo.expand(frontier)
            rows = torch.as_tensor(frontier)
            going_on = memo.outcome[rows] == Outcome.STEP  # (F, A)
            reached = {int(n) for n in memo.next_node[rows][going_on].tolist()} - seen
            if not reached or len(seen) + len(reached) > self.max_nodes:
                break
            seen |= reached
            frontier = sorted(reached)
        # ---- dynamic programming over those nodes ----
        nodes = torch.as_tensor(sorted(seen))  # (N,)
        position = torch.full((memo.n_nodes,), -1, dtype=torch.long)
        position[nodes] = torch.arange(len(nodes))
        expanded = memo.next_node[nodes, 0] >= 0  # (N,)
        outcome = memo.outcome[nodes]  # (N, A)
        reward = torch.where(expanded[:, None], memo.reward[nodes], 0.0)  # (N, A), penalty in

        next_position = position[memo.next_node[nodes].clamp(min=0)]  # (N, A), -1: not kept
        goes_on = expanded[:, None] & (outcome == Outcome.STEP) & (next_position >= 0)  # (N, A)
        value = torch.zeros(len(nodes))  # (N,)
        for _ in range(self.horizon - 1):
            future = torch.where(goes_on, value[next_position.clamp(min=0)], 0.0)  # (N, A)
            value = torch.where(expanded, (reward + self.gamma * future).amax(1), 0.0)
        r = int(position[root])
        future = torch.where(goes_on[r], value[next_position[r].clamp(min=0)], 0.0)  # (A,)
        return (reward[r] + self.gamma * future).double().numpy()
