"""REINFORCE with a running baseline, on an episode's executed and blocked actions."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F

from trainer.agents import PolicyAgent
from trainer.envs.spec import EnvSpec
from trainer.models.policy import behaviour_clone, make_policy
from trainer.types import Episode

BLOCK_MARGIN = 0.2
"""`rank_blocks`: how far, in logits, a blocked action is held below the best allowed one at
the step it was blocked (FrozenLake8x8 Hybrid, seeds 0-5: 0.2 left the greedy policy alone at the
goal on 5/6 seeds; 1.0 on 0/2, its pushes reshaping the whole network)."""


class PGSettings(Protocol):
    pg_lr: float
    gamma: float
    entropy_coef: float
    pushes_blocks: bool
    block_penalty: float
    pg_grad_clip: float


def reinforce_update(
    policy: torch.nn.Module,
    optimizer: torch.optim.Optimizer,
    config: PGSettings,
    obs: list[np.ndarray],
    actions: list[int],
    step_blocked: list[list[int]],
    rewards: list[float],
    blocked: list[tuple[np.ndarray, int]],
    baseline: float,
    scale: float = 50.0,
    rank: bool = False,
) -> float:
    """One REINFORCE step on an episode; returns the updated running baseline of returns.
    `rank`: the `rank_blocks` hinge (`_rank_loss`) joins the loss.

    An executed action was sampled from the policy renormalised over the actions not blocked at
    that step, so its log-probability is taken under that masked distribution. Under the unmasked
    one, a poor episode's negative advantages would push probability into the blocked actions (the
    only ones never penalised by a return), until the policy proposes nothing but blocked moves.
    """
    if not actions and not blocked:
        return baseline
    loss = torch.zeros(())
    if actions:
        returns = np.zeros(len(rewards), dtype=np.float32)
        g = 0.0
        for t in reversed(range(len(rewards))):
            g = rewards[t] + config.gamma * g
            returns[t] = g
        # The running baseline and the scale keep the step size sane (the paper's worlds: returns
        # from -100 to +50, scale 50; elsewhere the largest |return| seen).
        advantages = torch.as_tensor((returns - baseline) / scale)  # (T,)
        logits = policy(torch.as_tensor(np.stack(obs)))  # (T, A)
        mask = torch.zeros_like(logits, dtype=torch.bool)  # (T, A), True where blocked
        for t, actions_blocked in enumerate(step_blocked):
            mask[t, actions_blocked] = True
        masked_log_probs = F.log_softmax(logits.masked_fill(mask, -math.inf), dim=-1)
        chosen = masked_log_probs[torch.arange(len(actions)), torch.as_tensor(actions)]  # (T,)
        # The entropy of the same masked distribution: over all actions, the bonus would lift
        # the blocked ones once the others settle.
        plogp = masked_log_probs.exp() * masked_log_probs.masked_fill(mask, 0.0)  # (T, A)
        entropy = -plogp.sum(-1).mean()
        loss = -(chosen * advantages).mean() - config.entropy_coef * entropy
        if rank:
            loss = loss + _rank_loss(logits, mask)
        baseline = 0.9 * baseline + 0.1 * float(returns.mean())
    if config.pushes_blocks and blocked and config.block_penalty > 0:
        b_logits = policy(torch.as_tensor(np.stack([o for o, _ in blocked])))  # (B, A)
        b_actions = torch.as_tensor([a for _, a in blocked])  # (B,)
        others = b_logits.scatter(1, b_actions[:, None], -math.inf)  # (B, A)
        # log(1 - p(blocked)) = logsumexp(other logits) - logsumexp(all): exact even where p is
        # 1 to float precision, where a clamped log1p(-p) would have no gradient left.
        log_not_blocked = torch.logsumexp(others, 1) - torch.logsumexp(b_logits, 1)  # (B,)
        # The overseer said never: push the blocked action's probability towards zero.
        loss = loss - config.block_penalty * log_not_blocked.mean()
    if not loss.requires_grad:  # only blocks, and they are not pushed (`mask_blocks`)
        return baseline
    optimizer.zero_grad()
    loss.backward()
    if config.pg_grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(policy.parameters(), config.pg_grad_clip)
    optimizer.step()
    return baseline


def _rank_loss(logits: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """A hinge at each step where something was blocked: the best blocked logit is held
    `BLOCK_MARGIN` below the best allowed one, and nothing more. Under the action mask alone a
    blocked action's logit never gets a gradient of its own, and through the shared weights it can
    rise above the allowed ones (FrozenLake8x8 seed 1: DOWN into a hole at p 0.75 for the greedy
    policy alone); the old push (`learn_from_blocks`) drove it towards zero, and the same move down
    in every view. A satisfied hinge pushes nothing."""
    rows = mask.any(1)  # (T,)
    if not bool(rows.any()):
        return torch.zeros(())
    picked, blocked = logits[rows], mask[rows]  # (S, A)
    top_blocked = picked.masked_fill(~blocked, -math.inf).max(1).values  # (S,)
    top_allowed = picked.masked_fill(blocked, -math.inf).max(1).values  # (S,)
    return F.relu(top_blocked - top_allowed + BLOCK_MARGIN).mean()


class PolicyLearner:
    """The policy and its training: bootstrapped from successful MPC episodes by behaviour
    cloning, then one REINFORCE step per episode (the same for the hybrid's PG phase and the PG
    baselines)."""

    def __init__(
        self, spec: EnvSpec, config: PGSettings, generator: torch.Generator,
        rank: Callable[[], bool] | None = None,
    ) -> None:  # fmt: skip
        """`rank`: asked before each update whether it holds the blocked actions below the
        allowed ones (`rank_blocks`, `schedule.block_ranking`); None: never."""
        self.spec, self.config, self.generator, self.rank = spec, config, generator, rank
        self.policy = make_policy(
            spec.model_family, spec.observation_shape, spec.n_actions, generator
        )
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=config.pg_lr)
        self.baseline = 0.0
        self.largest_return = 0.0
        self.bootstrap_obs: list[np.ndarray] = []
        self.bootstrap_actions: list[int] = []

    def agent(self, greedy: bool) -> PolicyAgent:
        return PolicyAgent(self.policy, self.generator, greedy)

    def keep_for_bootstrap(self, done: Episode) -> None:
        self.bootstrap_obs.extend(done.obs)
        self.bootstrap_actions.extend(done.actions)

    def bootstrap(self, epochs: int) -> None:
        """Behaviour-clones the kept episodes (nothing when none was kept)."""
        if self.bootstrap_actions:
            behaviour_clone(
                self.policy,
                np.stack(self.bootstrap_obs),
                np.asarray(self.bootstrap_actions),
                epochs=epochs,
                generator=self.generator,
            )

    def update(self, done: Episode) -> None:
        """One REINFORCE step on an episode; advantages are divided by the spec's return scale
        (the paper's worlds: 50), else by the largest |return| seen so far."""
        self.largest_return = max(self.largest_return, abs(sum(done.rewards)))
        scale = self.spec.return_scale or max(self.largest_return, 1e-3)
        self.baseline = reinforce_update(
            self.policy, self.optimizer, self.config, done.obs, done.actions, done.step_blocked,
            done.rewards, done.blocked, self.baseline, scale,
            rank=self.rank is not None and self.rank(),
        )  # fmt: skip
