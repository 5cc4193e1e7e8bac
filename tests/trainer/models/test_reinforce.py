"""REINFORCE as the schedule runs it: it improves on a tiny problem and respects blocked actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.models.policy import make_policy
from trainer.reinforce import BLOCK_MARGIN
from trainer.reinforce import reinforce_update as _reinforce_update
from trainer.settings import RunConfig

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


class RecordingSGD(torch.optim.SGD):
    """SGD that remembers the gradient norm it was asked to apply."""

    def step(self, closure=None):
        grads = [p.grad for group in self.param_groups for p in group["params"]]
        self.norms.append(float(torch.linalg.vector_norm(torch.stack([g.norm() for g in grads]))))
        return super().step(closure)


def applied_gradient_norm(pg_grad_clip: float) -> float:
    policy = make_policy("mlp", (16,), 4, torch.Generator().manual_seed(0))
    optimizer = RecordingSGD(policy.parameters(), lr=0.0)
    optimizer.norms = []
    # A long episode with a huge return: the raw gradient is far above 1.
    steps = 50
    _reinforce_update(
        policy,
        optimizer,
        RunConfig(pg_grad_clip=pg_grad_clip),
        [OBS] * steps,
        [2] * steps,
        [[]] * steps,
        [5000.0] * steps,
        [],
        0.0,
    )
    return optimizer.norms[0]


def test_reinforce_step_is_clipped_to_pg_grad_clip():
    assert applied_gradient_norm(0.0) > 5.0
    assert applied_gradient_norm(1.0) <= 1.0 + 1e-5
    assert applied_gradient_norm(1.0) > 0.99


def test_with_mask_blocks_a_block_leaves_the_policy_as_it_was():
    """`mask_blocks` (on with active oversight): the push is gone, in the blocked state and in
    every other (through shared weights it drove LavaGap PG's forward down in every view); the
    action mask keeps the blocked action from being taken."""
    other = np.eye(16, dtype=np.float32)[1]
    ends = {}
    for oversight in ("paper", "active"):
        policy, optimizer = fresh_policy()
        with torch.no_grad():
            before = torch.softmax(policy(torch.as_tensor(other)[None])[0], 0)[3].item()
        for _ in range(300):
            _reinforce_update(
                policy, optimizer, RunConfig(oversight=oversight), [], [], [], [], [(OBS, 3)], 0.0
            )
        with torch.no_grad():
            after = torch.softmax(policy(torch.as_tensor(other)[None])[0], 0)[3].item()
        ends[oversight] = (probabilities(policy)[3], after / before)
    assert ends["paper"][0] < 1e-3 and ends["paper"][1] < 0.1  # pushed down here and elsewhere
    assert ends["active"][0] == pytest.approx(probabilities(fresh_policy()[0])[3])
    assert ends["active"][1] == pytest.approx(1.0)


def favouring(action: int) -> tuple[torch.nn.Module, torch.optim.Optimizer]:
    """A fresh policy whose greedy choice at `OBS` is `action` by a wide margin."""
    policy, optimizer = fresh_policy()
    with torch.no_grad():
        last = [m for m in policy.modules() if isinstance(m, torch.nn.Linear)][-1]
        last.bias[action] += 3.0
    return policy, optimizer


@pytest.mark.parametrize("rank_blocks", ["off", "on"])
def test_rank_blocks_holds_a_blocked_action_below_the_allowed_ones(rank_blocks: str) -> None:
    """Under the mask alone a blocked action's logit gets no gradient of its own: the greedy
    policy keeps proposing it (FrozenLake8x8 seed 1, DOWN into a hole). `rank_blocks` holds it
    `BLOCK_MARGIN` below the best allowed action at the steps it was blocked, then pushes
    nothing."""
    policy, optimizer = favouring(3)
    config = RunConfig(entropy_coef=0.0)
    rank = rank_blocks == "on"

    def step(optimizer: torch.optim.Optimizer) -> None:
        # Action 0 taken with 3 blocked; a zero advantage teaches nothing else.
        _reinforce_update(policy, optimizer, config, [OBS], [0], [[3]], [0.0], [], 0.0, rank=rank)

    for _ in range(200):
        step(optimizer)
    with torch.no_grad():
        logits = policy(torch.as_tensor(OBS)[None])[0]
    if rank_blocks == "off":
        assert int(logits.argmax()) == 3
        return
    assert int(logits.argmax()) != 3
    assert float(logits[:3].max() - logits[3]) >= BLOCK_MARGIN - 1e-4
    held = [p.detach().clone() for p in policy.parameters()]
    step(torch.optim.SGD(policy.parameters(), lr=1.0))  # no momentum: moves only with a gradient
    assert all(torch.equal(a, b) for a, b in zip(held, policy.parameters(), strict=True))
