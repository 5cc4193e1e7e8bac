"""Planning on a memoised model equals planning on the model itself (one-hot observations)."""

from __future__ import annotations

import numpy as np
import torch

from trainer.envs import resolve_env
from trainer.models.dynamics import make_dynamics
from trainer.planning.mpc import MemoisedModel, RandomShootingMPC, model_step_fn


def test_memoised_model_scores_like_the_model() -> None:
    spec = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    model = make_dynamics(spec.codec, spec.n_actions, torch.Generator().manual_seed(0), True)
    env = spec.make()
    raw, _ = env.reset(seed=0)
    obs = spec.codec.encode(raw)
    scores = []
    memo = MemoisedModel(model, capacity=4)  # small, so the tables have to grow
    for step_fn, encode in ((model_step_fn(model), None), (memo.step, memo.encode)):
        mpc = RandomShootingMPC(
            step_fn, spec.n_actions, None, 4, 140, torch.Generator().manual_seed(1), encode,
            catastrophe_penalty=-5.0,
        )  # fmt: skip
        scores.append(np.array([mpc.first_action_scores(obs) for _ in range(3)]))
    np.testing.assert_allclose(scores[1], scores[0], atol=1e-5)
    assert memo.n_nodes > 4 and len(memo.next_node) >= memo.n_nodes
