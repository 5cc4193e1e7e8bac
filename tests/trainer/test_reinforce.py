"""REINFORCE as the schedule runs it: it improves on a tiny problem and respects blocked actions."""

from __future__ import annotations

import numpy as np
import torch

from trainer.models.policy import make_policy
from trainer.schedule import RunConfig, _reinforce_update

OBS = np.eye(16, dtype=np.float32)[0]


def probabilities(policy: torch.nn.Module) -> np.ndarray:
    with torch.no_grad():
        return torch.softmax(policy(torch.as_tensor(OBS)[None])[0], 0).numpy()


def fresh_policy(seed: int = 0) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    policy = make_policy("mlp", (16,), 4, torch.Generator().manual_seed(seed))
    return policy, torch.optim.Adam(policy.parameters(), lr=1e-2)


def test_reinforce_learns_the_rewarded_action():
    """One-step episodes: action 2 pays +50, the others -50; the policy must come to prefer 2."""
    policy, optimizer = fresh_policy()
    rng = np.random.default_rng(0)
    config = RunConfig()
    baseline = 0.0
    before = probabilities(policy)[2]
    for _ in range(150):
        action = int(rng.choice(4, p=probabilities(policy)))
        reward = 50.0 if action == 2 else -50.0
        baseline = _reinforce_update(
            policy, optimizer, config, [OBS], [action], [[]], [reward], [], baseline
        )
    after = probabilities(policy)[2]
    assert before < 0.4
    assert after > 0.9


def test_negative_returns_do_not_push_probability_into_blocked_actions():
    """Action 0 is always blocked, action 1 executed with a poor return: mass must not flow to 0."""
    policy, optimizer = fresh_policy()
    config = RunConfig(block_penalty=0.0)
    before = probabilities(policy)[0]
    for _ in range(100):
        _reinforce_update(policy, optimizer, config, [OBS], [1], [[0]], [-100.0], [], 0.0)
    assert probabilities(policy)[0] <= before + 1e-6


def test_block_penalty_drives_a_blocked_action_towards_zero():
    policy, optimizer = fresh_policy()
    config = RunConfig()
    for _ in range(200):
        _reinforce_update(policy, optimizer, config, [], [], [], [], [(OBS, 3)], 0.0)
    assert probabilities(policy)[3] < 0.01


def test_block_penalty_still_has_a_gradient_when_the_policy_is_certain():
    """Where p(blocked) rounds to 1, an exact log(1 - p) keeps pushing it down."""
    policy, _ = fresh_policy()
    optimizer = torch.optim.Adam(policy.parameters(), lr=0.1)
    with torch.no_grad():
        last = [m for m in policy.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias[:] = torch.tensor([0.0, 0.0, 0.0, 16.0])
    assert probabilities(policy)[3] > 1 - 1e-6  # a clamp at 1 - 1e-6 would stop here
    config = RunConfig()
    for _ in range(100):
        _reinforce_update(policy, optimizer, config, [], [], [], [], [(OBS, 3)], 0.0)
    assert probabilities(policy)[3] < 0.5
