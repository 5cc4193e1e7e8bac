"""Planning on a memoised model equals planning on the model itself (one-hot observations)."""

from __future__ import annotations

import numpy as np
import torch

from trainer.envs import resolve_env
from trainer.models.dynamics import DynamicsModel, make_dynamics
from trainer.planning.graph import GraphSearchMPC
from trainer.planning.mpc import RandomShootingMPC, choose, model_step_fn
from trainer.planning.tabulated import ModelTable
from trainer.types import Outcome


def test_memoised_model_scores_like_the_model() -> None:
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    model = make_dynamics(spec.codec, spec.n_actions, torch.Generator().manual_seed(0), True)
    env = spec.make()
    raw, _ = env.reset(seed=0)
    obs = spec.codec.encode(raw)
    scores = []
    memo = ModelTable.exact(model, capacity=4)  # small, so the tables have to grow
    for step_fn, encode in ((model_step_fn(model), None), (memo.step, memo.encode)):
        mpc = RandomShootingMPC(
            step_fn, spec.n_actions, None, 4, 140, torch.Generator().manual_seed(1), encode,
            catastrophe_penalty=-5.0,
        )  # fmt: skip
        scores.append(np.array([mpc.first_action_scores(obs) for _ in range(3)]))
    np.testing.assert_allclose(scores[1], scores[0], atol=1e-5)
    assert memo.n_nodes > 4 and len(memo.next_node) >= memo.n_nodes


class TrueLakeModel(DynamicsModel):
    """FrozenLake8x8's true dynamics dressed as a dynamics model: one-hot cell in, one-hot out."""

    def __init__(self, table: dict) -> None:
        super().__init__((64,), 4)
        self.table = table

    def predict_with_reward(self, obs: torch.Tensor, actions: torch.Tensor):  # noqa: ANN201
        cells = obs.argmax(1).tolist()
        next_obs = torch.zeros(len(cells), 64)
        logits = torch.zeros(len(cells), 3)
        for i, (cell, action) in enumerate(zip(cells, actions.tolist(), strict=True)):
            ((_, to, reward, done),) = self.table[cell][action]
            next_obs[i, to] = 1.0
            logits[i, Outcome.CATASTROPHE if done and reward <= 0 else int(done)] = 1.0
        return next_obs, logits, None


def test_graph_search_walks_the_shortest_safe_path_on_the_true_model() -> None:
    """14 moves to a sparse goal: random shooting cannot see it, the exhaustive search does."""
    spec = resolve_env("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward")
    env = spec.make()
    planning_reward = {Outcome.STEP: 0.0, Outcome.GOAL: 1.0, Outcome.CATASTROPHE: -33.0}
    mpc = GraphSearchMPC(ModelTable.exact(TrueLakeModel(env.unwrapped.P), planning_reward), 32)
    raw, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    steps, terminated, truncated = 0, False, False
    while not (terminated or truncated):
        action = choose(mpc.first_action_scores(spec.codec.encode(raw)), set(), rng)
        raw, reward, terminated, truncated, _ = env.step(action)
        steps += 1
    assert (reward, terminated, steps) == (1.0, True, 14)
    assert mpc.memo.n_nodes <= 64


def test_kept_scores_are_what_a_fresh_search_finds() -> None:
    """A root scored before is not searched again while no row was filled since; once another
    root's search fills rows, it is, and every answer equals a search on a fresh table."""
    spec = resolve_env("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward")
    env = spec.make()
    planning_reward = {Outcome.STEP: 0.0, Outcome.GOAL: 1.0, Outcome.CATASTROPHE: -33.0}
    model = TrueLakeModel(env.unwrapped.P)
    mpc = GraphSearchMPC(ModelTable.exact(model, planning_reward), 6)
    searches = []
    search = mpc._search
    mpc._search = lambda root: searches.append(root) or search(root)  # type: ignore[method-assign]

    def cell(i: int) -> np.ndarray:
        return np.eye(64, dtype=np.float32)[i]

    answers = [(i, mpc.first_action_scores(cell(i))) for i in (0, 0, 50, 0, 0)]
    assert len(searches) == 3  # 0; 0 kept; 50, filling rows; 0 searched again; then kept
    answers[1][1][:] = 99.0  # a caller's copy: what is kept does not change
    for i, scores in answers[2:]:
        fresh = GraphSearchMPC(ModelTable.exact(model, planning_reward), 6)
        np.testing.assert_array_equal(scores, fresh.first_action_scores(cell(i)))
    np.testing.assert_array_equal(mpc.first_action_scores(cell(0)), answers[0][1])
