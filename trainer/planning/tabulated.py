"""The dynamics model as a table per (observation, action): what the planners roll out on.

A rollout on a learned model of a discrete world only ever feeds the model observations the model
itself produced, and they crowd into a few hundred distinct ones; so the model is run once per
distinct (observation, action) and its prediction kept as a table (node, action) -> (next node,
outcome, reward), a rollout on which is one gather per horizon step. Two rules say when two
observations are the same node: exact bytes for one-hot observations (`MemoisedModel`, filled
lazily as rollouts reach a pair), the nearest known frame within a tolerance for images
(`LearnedTransitionTable`, filled at once after each fit).
"""

from __future__ import annotations

import numpy as np
import torch

from trainer.models.dynamics import DynamicsModel, unique_rows
from trainer.types import Outcome


def as_float_tensor(obs: np.ndarray) -> torch.Tensor:
    """A real observation as the float32 tensor the models read."""
    return torch.as_tensor(np.asarray(obs), dtype=torch.float32)


def terminal_catastrophe(outcome: int) -> float:
    return 1.0 if outcome == Outcome.CATASTROPHE else 0.0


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
        return torch.tensor(self._node(as_float_tensor(obs).flatten()))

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


class LearnedTransitionTable:
    """The dynamics model evaluated once on every observation a rollout can reach, as a table.

    Why: the island CNN costs about 11M multiply-adds per sample (0.5-2 ms on 2 CPU cores), so
    K x H forward passes per real step would take seconds per action, while a whole island run has
    a few minutes. But the env's observations form a small finite set (one frame per agent
    position), and a rollout only ever feeds the model observations the model itself produced. So,
    after each refit, this runs the model once on every distinct observation seen so far x every
    action (batched), and snaps each predicted frame to the nearest node (L2) when it lies within
    `tolerance`; otherwise the prediction becomes a new node, itself expanded in turn, up to
    `max_nodes` (beyond that, predictions snap to the nearest node whatever the distance). The
    result is the table (node, action) -> (next node, outcome), a rollout on which is one gather
    per horizon step.

    What it changes: a rollout on the table equals a rollout on the model except that each
    predicted frame is replaced by the node within `tolerance` of it (by default half the smallest
    distance between two distinct real observations, so the snap is never ambiguous among them).
    Predictions whose outcome is terminal are snapped to the nearest node without growing the table:
    the planner stops scoring a sequence there, so where it goes next never matters.
    """

    def __init__(
        self,
        model: DynamicsModel,
        known_obs: np.ndarray,
        tolerance: float | None = None,
        max_nodes: int = 256,
        batch_size: int = 256,
    ) -> None:
        """
        Args:
            model: a fitted dynamics model.
            known_obs: (M, *obs_shape) real observations seen so far (duplicates are fine).
            tolerance: L2 snapping radius; None for half the smallest gap between known ones.
            max_nodes: cap on the number of nodes, known and predicted.
            batch_size: model inputs per forward pass while expanding.
        """
        self.model = model
        self.n_actions = model.n_actions
        self.max_nodes = max_nodes
        self.batch_size = batch_size
        index, _ = unique_rows(known_obs)
        distinct = torch.as_tensor(known_obs[index], dtype=torch.float32)  # (M, *obs_shape)
        if len(distinct) > max_nodes:
            raise ValueError(f"{len(distinct)} distinct observations exceed max_nodes={max_nodes}.")
        flat = distinct.flatten(1)  # (M, D)
        if tolerance is None:
            gaps = torch.cdist(flat, flat)  # (M, M)
            gaps.fill_diagonal_(float("inf"))
            tolerance = 0.5 * float(gaps.min()) if len(flat) > 1 else 0.0
        self.tolerance = tolerance
        self.nodes = flat  # (M, D), grows as predictions add nodes
        self.n_known = len(flat)
        self.next_node = torch.zeros((0, self.n_actions), dtype=torch.long)  # (M, A)
        self.outcome = torch.zeros((0, self.n_actions), dtype=torch.long)  # (M, A)
        self.reward: torch.Tensor | None = None
        """(M, A) predicted env rewards, for a model with a reward head."""
        self.forced_snaps = 0
        """Predictions snapped beyond `tolerance` because the table was full."""
        self._expand()

    @property
    def n_nodes(self) -> int:
        return len(self.nodes)

    def _nearest(self, frame: torch.Tensor) -> tuple[int, float]:
        distances = torch.cdist(frame[None], self.nodes)[0]  # (M,)
        node = int(distances.argmin())
        return node, float(distances[node])

    def _expand(self) -> None:
        """Fills the table rows of every node without one, adding predicted nodes as needed."""
        obs_shape = self.model.obs_shape
        while len(self.next_node) < self.n_nodes:
            frontier = torch.arange(len(self.next_node), self.n_nodes)  # (F,)
            pairs_node = frontier.repeat_interleave(self.n_actions)  # (F*A,)
            pairs_action = torch.arange(self.n_actions).repeat(len(frontier))  # (F*A,)
            frames, outcomes, rewards = [], [], []
            for start in range(0, len(pairs_node), self.batch_size):
                chunk = slice(start, start + self.batch_size)
                obs = self.nodes[pairs_node[chunk]].view(-1, *obs_shape)  # (B, *obs_shape)
                if self.model.reward_head is None:  # `predict` is what such a model defines
                    next_obs, logits = self.model.predict(obs, pairs_action[chunk])
                    reward = None
                else:
                    next_obs, logits, reward = self.model.predict_with_reward(
                        obs, pairs_action[chunk]
                    )
                frames.append(next_obs.flatten(1))
                outcomes.append(logits.argmax(dim=1))
                if reward is not None:
                    rewards.append(reward)
            predicted = torch.cat(frames)  # (F*A, D)
            predicted_outcome = torch.cat(outcomes)  # (F*A,)

            targets = torch.empty(len(predicted), dtype=torch.long)  # (F*A,)
            for i, frame in enumerate(predicted):
                node, distance = self._nearest(frame)
                terminal = int(predicted_outcome[i]) != Outcome.STEP
                if distance > self.tolerance and not terminal:
                    if self.n_nodes < self.max_nodes:
                        self.nodes = torch.cat([self.nodes, frame[None]])
                        node = self.n_nodes - 1
                    else:
                        self.forced_snaps += 1
                targets[i] = node
            self.next_node = torch.cat([self.next_node, targets.view(-1, self.n_actions)])
            self.outcome = torch.cat([self.outcome, predicted_outcome.view(-1, self.n_actions)])
            if rewards:
                new = torch.cat(rewards).view(-1, self.n_actions)  # (F, A)
                self.reward = new if self.reward is None else torch.cat([self.reward, new])

    def encode(self, obs: np.ndarray) -> torch.Tensor:
        """The node of a real observation, as a 0-d long tensor; an unseen one is added first."""
        frame = as_float_tensor(obs).flatten()  # (D,)
        node, distance = self._nearest(frame)
        if distance > self.tolerance and self.n_nodes < self.max_nodes:
            self.nodes = torch.cat([self.nodes, frame[None]])
            node = self.n_nodes - 1
            self._expand()
        return torch.tensor(node)

    def step(self, nodes: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """A `StepFn` on node indices: (K,) nodes, (K,) actions -> (K,) nodes, (K,) outcomes
        (and (K,) rewards for a model with a reward head)."""
        if self.reward is not None:
            return (
                self.next_node[nodes, actions],
                self.outcome[nodes, actions],
                self.reward[nodes, actions],
            )
        return self.next_node[nodes, actions], self.outcome[nodes, actions]
