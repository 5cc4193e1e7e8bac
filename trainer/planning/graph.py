"""Planning on a learned model of a world whose observations are one-hots: an exhaustive search
(`GraphSearchMPC`) on the model memoised per distinct (observation, action)
(`trainer.planning.tabulated.ModelTable.exact`)."""

from __future__ import annotations

import numpy as np
import torch

from trainer.planning.tabulated import ModelTable
from trainer.types import Outcome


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

    A root's scores are kept until a row of the table is filled again: the search reads only
    filled rows, so with none filled since, it would read the same ones and score the same (an
    agent revisits a few dozen real observations thousands of times).
    """

    def __init__(
        self, memo: ModelTable, horizon: int, gamma: float = 0.99, max_nodes: int = 8_000
    ) -> None:
        assert memo.rewarded, "a model without a reward head needs a planning_reward"
        self.memo, self.horizon, self.gamma, self.max_nodes = memo, horizon, gamma, max_nodes
        self.n_actions = memo.n_actions
        self._scored: dict[int, tuple[int, np.ndarray]] = {}
        """root -> (the table's `fills` when it was scored, its scores)."""

    def first_action_scores(self, obs: np.ndarray) -> np.ndarray:
        root = int(self.memo.encode(obs))
        kept = self._scored.get(root)
        if kept is not None and kept[0] == self.memo.fills:
            return kept[1].copy()
        scores = self._search(root)
        self._scored[root] = (self.memo.fills, scores)  # after the fills of this search
        return scores.copy()

    def forbid(self, obs: np.ndarray, action: int) -> None:
        """A move the overseer blocked in a real observation: planned as a catastrophe from now
        on, wherever a predicted path meets that observation (`ModelTable.forbid`)."""
        self.memo.forbid(int(self.memo.encode(obs)), int(action))

    def _search(self, root: int) -> np.ndarray:
        memo = self.memo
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
