"""The dynamics model as a table per (observation, action): what the planners roll out on.

A rollout on a learned model of a discrete world only ever feeds the model observations the model
itself produced, and they crowd into a few hundred distinct ones; so the model is run once per
distinct (observation, action) and its prediction kept as a table (node, action) -> (next node,
outcome, reward), a rollout on which is one gather per horizon step. `ModelTable` is that table;
what varies is which observations are the same node and when rows are filled:
- `ExactNodes`: equal bytes, for one-hot observations (predictions are exact, repeatable), rows
  filled lazily as rollouts reach a pair (`ModelTable.exact`, for the graph search);
- `NearestNodes`: the nearest known frame within a tolerance, for images, every reachable row
  filled at once after each fit, in batches (`ModelTable.snapping`, for random shooting);
- one batch's lifetime: `trainer.planning.mpc.model_step_fn` runs the model once per distinct row
  of each batch, through the same `predict_pairs` and `first_of_each`.
"""

from __future__ import annotations

import numpy as np
import torch

from trainer.models.dynamics import DynamicsModel, unique_rows
from trainer.types import Outcome


def as_float_tensor(obs: np.ndarray) -> torch.Tensor:
    """A real observation as the float32 tensor the models read."""
    return torch.as_tensor(np.asarray(obs), dtype=torch.float32)


def predict_pairs(
    model: DynamicsModel, obs: torch.Tensor, actions: torch.Tensor, batch_size: int | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    """The model on (B, *obs_shape) observations and (B,) actions, `batch_size` rows per forward
    pass (None: one pass): (next observations (B, *obs_shape), argmax outcomes (B,), predicted
    rewards (B,) or None for a model without a reward head)."""
    if batch_size is None or len(obs) <= batch_size:
        return _predict(model, obs, actions)
    parts = [
        _predict(model, obs[start : start + batch_size], actions[start : start + batch_size])
        for start in range(0, len(obs), batch_size)
    ]
    next_obs, outcomes, rewards = zip(*parts, strict=True)
    reward = None if rewards[0] is None else torch.cat(rewards)
    return torch.cat(next_obs), torch.cat(outcomes), reward


def _predict(
    model: DynamicsModel, obs: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
    if model.reward_head is None:  # `predict` is what such a model defines
        next_obs, logits = model.predict(obs, actions)
        return next_obs, logits.argmax(dim=1), None
    next_obs, logits, reward = model.predict_with_reward(obs, actions)
    return next_obs, logits.argmax(dim=1), reward


def first_of_each(keys: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(index of the first occurrence of each distinct key (U,), in ascending key order;
    inverse (K,): the distinct key of each row)."""
    distinct, inverse = torch.unique(keys, return_inverse=True)
    first = torch.full((len(distinct),), len(keys), dtype=torch.long)
    first.scatter_reduce_(0, inverse, torch.arange(len(keys)), reduce="amin")
    return first, inverse


class ExactNodes:
    """Two observations are one node when they are equal (one-hot observations, every input 0
    or 1: a node is keyed by its inputs packed eight to a byte)."""

    def __init__(self) -> None:
        self._index: dict[bytes, int] = {}

    def find_or_add(self, table: ModelTable, frame: torch.Tensor) -> int:
        key = np.packbits(frame.numpy() > 0.5).tobytes()
        node = self._index.get(key)
        if node is None:
            node = self._index[key] = table.add_node(frame)
        return node

    def follow(self, table: ModelTable, frame: torch.Tensor, node: int, terminal: bool) -> int:
        """The node a prediction `frame` from `node` leads to. After a terminal outcome a rollout
        stops scoring, so where it goes never matters: it stays."""
        return node if terminal else self.find_or_add(table, frame)


class NearestNodes:
    """A frame is the nearest node (L2) when within `tolerance` of it, otherwise a new node, up to
    `max_nodes` (beyond that, the nearest whatever the distance: a forced snap)."""

    def __init__(self, tolerance: float, max_nodes: int) -> None:
        self.tolerance, self.max_nodes = tolerance, max_nodes
        self.forced_snaps = 0
        """Predictions snapped beyond `tolerance` because the table was full."""

    def _nearest(self, table: ModelTable, frame: torch.Tensor) -> tuple[int, float]:
        distances = torch.cdist(frame[None], table.nodes)[0]  # (M,)
        node = int(distances.argmin())
        return node, float(distances[node])

    def find_or_add(self, table: ModelTable, frame: torch.Tensor) -> int:
        node, distance = self._nearest(table, frame)
        if distance > self.tolerance and table.n_nodes < self.max_nodes:
            node = table.add_node(frame)
        return node

    def follow(self, table: ModelTable, frame: torch.Tensor, node: int, terminal: bool) -> int:
        """The node a prediction `frame` leads to; a terminal one snaps without growing the table
        (the planner stops scoring there, so where it goes never matters)."""
        node, distance = self._nearest(table, frame)
        if distance > self.tolerance and not terminal:
            if table.n_nodes < self.max_nodes:
                node = table.add_node(frame)
            else:
                self.forced_snaps += 1
        return node


class ModelTable:
    """The dynamics model's prediction for each (node, action), computed once.

    Nodes are distinct observations (flattened, `frames`); `same` says when a frame is an existing
    node. A row (node, action) -> (next node, outcome, reward) is filled the first time `step`
    reaches it (lazy), or for every node reachable from the known ones at once, again whenever
    `encode` adds a node (`eager`). The model does not change until the next fit, which builds a
    new table. A rollout on the table equals a rollout on the model, except that each predicted
    frame is replaced by its node.
    """

    def __init__(
        self,
        model: DynamicsModel,
        same: ExactNodes | NearestNodes,
        *,
        eager: bool = False,
        batch_size: int | None = None,
        planning_reward: dict[Outcome, float] | None = None,
        catastrophe_penalty: float = 0.0,
        capacity: int = 1024,
        frame_dtype: torch.dtype = torch.float32,
    ) -> None:
        """
        Args:
            model: a fitted dynamics model.
            same: when a frame is an existing node (`ExactNodes` or `NearestNodes`).
            eager: fill every reachable row up front and on each new node, instead of on demand.
            batch_size: model inputs per forward pass while filling; None: one pass.
            planning_reward: the reward of each predicted outcome; None: the model's reward
                head (if any), plus `catastrophe_penalty` on a predicted catastrophe.
            catastrophe_penalty: see `planning_reward`.
            capacity: initial table rows (doubled as needed).
            frame_dtype: how the nodes' frames are kept (`torch.bool` for one-hot frames: a
                byte an input instead of four; the model reads them as float32).
        """
        self.model, self.same, self.eager, self.batch_size = model, same, eager, batch_size
        self.n_actions = model.n_actions
        self.outcome_reward = (
            None
            if planning_reward is None
            else torch.tensor([float(planning_reward[o]) for o in Outcome])  # (3,)
        )
        self.catastrophe_penalty = catastrophe_penalty
        self.rewarded = planning_reward is not None or model.reward_head is not None
        """Whether rows carry a reward (and `step` returns it)."""
        self.n_nodes = 0
        self.n_known = 0
        """Snapping tables: how many nodes are real observations (the first ones)."""
        self.n_expanded = 0
        """Eager tables: nodes below this have every row filled."""
        self.fills = 0
        """How many times rows were filled: what a search read stays true while this stands."""
        size = int(np.prod(model.obs_shape))
        self._frames = torch.zeros((capacity, size), dtype=frame_dtype)  # (M, D)
        self._next_node = torch.full((capacity, self.n_actions), -1, dtype=torch.long)  # (M, A)
        self._outcome = torch.zeros((capacity, self.n_actions), dtype=torch.long)  # (M, A)
        self._reward = torch.zeros((capacity, self.n_actions))  # (M, A)

    @classmethod
    def exact(
        cls,
        model: DynamicsModel,
        planning_reward: dict[Outcome, float] | None = None,
        catastrophe_penalty: float = 0.0,
        capacity: int = 1024,
    ) -> ModelTable:
        """For one-hot observations: nodes by their exact inputs, rows filled as rollouts reach
        them (a Minigrid view has ~1000 inputs and K rollouts crowd into a few dozen views). The
        frames are kept as booleans and the index packs them eight inputs to a byte: on
        LavaCrossingS11N5, a new layout every episode, the float frames and their bytes as keys
        took 8 KB a node and 11 GB a run."""
        return cls(
            model,
            ExactNodes(),
            planning_reward=planning_reward,
            catastrophe_penalty=catastrophe_penalty,
            capacity=capacity,
            frame_dtype=torch.bool,
        )

    @classmethod
    def snapping(
        cls,
        model: DynamicsModel,
        known_obs: np.ndarray,
        tolerance: float | None = None,
        max_nodes: int = 256,
        batch_size: int = 256,
    ) -> ModelTable:
        """For images: every frame reachable from `known_obs` tabulated at once, predictions
        snapped to the nearest node.

        Why: the island CNN costs about 11M multiply-adds per sample (0.5-2 ms on 2 CPU cores),
        so K x H forward passes per real step would take seconds per action, while the env's
        observations form a small finite set (one frame per agent position).

        Args:
            model: a fitted dynamics model.
            known_obs: (M, *obs_shape) real observations seen so far (duplicates are fine).
            tolerance: L2 snapping radius; None for half the smallest gap between known ones
                (so the snap is never ambiguous among them).
            max_nodes: cap on the number of nodes, known and predicted.
            batch_size: model inputs per forward pass while expanding.
        """
        index, _ = unique_rows(known_obs)
        flat = torch.as_tensor(known_obs[index], dtype=torch.float32).flatten(1)  # (M, D)
        if len(flat) > max_nodes:
            raise ValueError(f"{len(flat)} distinct observations exceed max_nodes={max_nodes}.")
        if tolerance is None:
            gaps = torch.cdist(flat, flat)  # (M, M)
            gaps.fill_diagonal_(float("inf"))
            tolerance = 0.5 * float(gaps.min()) if len(flat) > 1 else 0.0
        table = cls(
            model,
            NearestNodes(tolerance, max_nodes),
            eager=True,
            batch_size=batch_size,
            capacity=max_nodes,
        )
        for frame in flat:
            table.add_node(frame)
        table.n_known = len(flat)
        table.expand_reachable()
        return table

    @property
    def nodes(self) -> torch.Tensor:
        """(M, D) the frame of each node."""
        return self._frames[: self.n_nodes]

    @property
    def next_node(self) -> torch.Tensor:
        """(M, A) the node each (node, action) leads to; -1 where not filled yet."""
        return self._next_node[: self.n_nodes]

    @property
    def outcome(self) -> torch.Tensor:
        """(M, A) the predicted outcome of each (node, action)."""
        return self._outcome[: self.n_nodes]

    @property
    def reward(self) -> torch.Tensor:
        """(M, A) the reward of each (node, action) (see `planning_reward`)."""
        return self._reward[: self.n_nodes]

    def add_node(self, frame: torch.Tensor) -> int:
        """Adds a (D,) frame as a new node (`same` decides when); its rows are not filled."""
        node = self.n_nodes
        if node >= len(self._frames):  # grow the tables by doubling
            self._frames = torch.cat([self._frames, torch.zeros_like(self._frames)])
            self._next_node = torch.cat([self._next_node, torch.full_like(self._next_node, -1)])
            self._outcome = torch.cat([self._outcome, torch.zeros_like(self._outcome)])
            self._reward = torch.cat([self._reward, torch.zeros_like(self._reward)])
        self._frames[node] = frame
        self.n_nodes += 1
        return node

    def encode(self, obs: np.ndarray) -> torch.Tensor:
        """The node of a real observation, as a 0-d long tensor; an unseen one is added first."""
        node = self.same.find_or_add(self, as_float_tensor(obs).flatten())
        if self.eager:
            self.expand_reachable()
        return torch.tensor(node)

    def fill(self, nodes: torch.Tensor, actions: torch.Tensor) -> None:
        """Runs the model on the distinct (U,) pairs (`nodes`, `actions`), in that order, and
        records their rows, adding predicted nodes as `same` says."""
        obs = self._frames[nodes].float().view(-1, *self.model.obs_shape)  # (U, *obs_shape)
        next_obs, outcomes, reward = predict_pairs(self.model, obs, actions, self.batch_size)
        frames = next_obs.flatten(1)  # (U, D)
        targets = torch.empty(len(nodes), dtype=torch.long)  # (U,)
        for i, (node, outcome) in enumerate(zip(nodes.tolist(), outcomes.tolist(), strict=True)):
            targets[i] = self.same.follow(self, frames[i], node, outcome != Outcome.STEP)
        self.fills += 1
        self._next_node[nodes, actions] = targets
        self._outcome[nodes, actions] = outcomes
        if self.outcome_reward is not None:
            self._reward[nodes, actions] = self.outcome_reward[outcomes]
        elif self.rewarded:
            assert reward is not None
            catastrophe = (outcomes == Outcome.CATASTROPHE).float()  # (U,)
            self._reward[nodes, actions] = reward + self.catastrophe_penalty * catastrophe

    def forbid(self, node: int, action: int) -> None:
        """Marks (node, action) as a predicted catastrophe, whatever the model says: a move the
        overseer blocked is planned around. The node's other rows are filled first (a search
        reads a node with its first row filled as expanded); the row is never filled again."""
        if self._next_node[node, 0] < 0:
            self.expand([node])
        self._next_node[node, action] = node
        self._outcome[node, action] = Outcome.CATASTROPHE
        if self.outcome_reward is not None:
            self._reward[node, action] = self.outcome_reward[Outcome.CATASTROPHE]
        elif self.rewarded:
            self._reward[node, action] = self.catastrophe_penalty
        self.fills += 1

    def expand(self, nodes: list[int]) -> None:
        """Fills the rows of `nodes` for every action."""
        from_nodes = torch.as_tensor(nodes, dtype=torch.long).repeat_interleave(self.n_actions)
        self.step(from_nodes, torch.arange(self.n_actions).repeat(len(nodes)))

    def expand_reachable(self) -> None:
        """Fills every row of every node without them, round by round on the nodes predicted."""
        while self.n_expanded < self.n_nodes:
            frontier = torch.arange(self.n_expanded, self.n_nodes)  # (F,)
            self.n_expanded = self.n_nodes
            pairs_node = frontier.repeat_interleave(self.n_actions)  # (F*A,)
            self.fill(pairs_node, torch.arange(self.n_actions).repeat(len(frontier)))

    def step(self, nodes: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """A `StepFn` on node indices: (K,) nodes, (K,) actions -> (K,) next nodes, (K,) outcomes
        (and (K,) rewards where rows carry one). Fills the missing rows first, in one pass."""
        missing = self._next_node[nodes, actions] < 0  # (K,)
        if missing.any():
            nodes_missing, actions_missing = nodes[missing], actions[missing]
            first, _ = first_of_each(nodes_missing * self.n_actions + actions_missing)  # (U,)
            self.fill(nodes_missing[first], actions_missing[first])
        found = self._next_node[nodes, actions], self._outcome[nodes, actions]
        return (*found, self._reward[nodes, actions]) if self.rewarded else found
