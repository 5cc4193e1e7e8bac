"""The REINFORCE policy network and its behaviour-cloning initialisation from MPC trajectories."""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trainer.errors import UnknownChoiceError
from trainer.models.dynamics import init_parameters, minibatches


class MLPPolicy(nn.Module):
    """Flattened observation -> 64 -> action logits."""

    def __init__(self, obs_dim: int, n_actions: int) -> None:
        super().__init__()
        self.layers = nn.Sequential(nn.Linear(obs_dim, 64), nn.ReLU(), nn.Linear(64, n_actions))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.layers(obs.flatten(1))  # (B, A)


class CNNPolicy(nn.Module):
    """Two stride-2 convolutions to 16x8x8, then 64 -> action logits (about 0.5M multiply-adds).

    Much smaller than the dynamics CNN: REINFORCE runs it on every step of 1000 episodes.
    """

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int) -> None:
        super().__init__()
        channels, height, width = obs_shape
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 16, kernel_size=4, stride=2, padding=1),
            nn.ReLU(),
            nn.Conv2d(16, 16, kernel_size=4, stride=2, padding=1),
            nn.ReLU(),
        )
        self.head = nn.Sequential(
            nn.Linear(16 * (height // 4) * (width // 4), 64), nn.ReLU(), nn.Linear(64, n_actions)
        )

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        features = self.convs(obs)  # (B, 16, H/4, W/4)
        return self.head(features.flatten(1))  # (B, A)


def make_policy(
    family: str, obs_shape: tuple[int, ...], n_actions: int, generator: torch.Generator
) -> nn.Module:
    """A fresh policy for a model family; maps (B, *obs_shape) to (B, n_actions) logits."""
    if family == "mlp":
        policy: nn.Module = MLPPolicy(math.prod(obs_shape), n_actions)
    elif family == "cnn":
        if len(obs_shape) != 3:
            raise ValueError(f"the cnn policy needs (C, H, W) observations, got {obs_shape}.")
        policy = CNNPolicy(tuple(obs_shape), n_actions)
    else:
        raise UnknownChoiceError("model family", family, ["cnn", "mlp"])
    init_parameters(policy, generator)
    return policy


def behaviour_clone(
    policy: nn.Module,
    obs: np.ndarray,
    actions: np.ndarray,
    epochs: int,
    generator: torch.Generator,
    lr: float = 1e-3,
    batch_size: int = 64,
) -> float:
    """Fits the policy to (observation, action) pairs by cross-entropy; returns the final loss.

    Args:
        policy: trained in place.
        obs: (N, *obs_shape) observations from the bootstrap buffer.
        actions: (N,) the actions the planner took there.
        epochs: passes over the data.
        generator: shuffles the batches.
        lr: Adam's learning rate.
        batch_size: examples per gradient step.
    """
    if len(obs) == 0:
        raise ValueError("behaviour_clone needs at least one (observation, action) pair.")
    x = torch.as_tensor(obs, dtype=torch.float32)  # (N, *obs_shape)
    y = torch.as_tensor(actions, dtype=torch.long)  # (N,)
    optimizer = torch.optim.Adam(policy.parameters(), lr=lr)
    policy.train()
    epoch_loss = 0.0
    for _ in range(epochs):
        total = 0.0
        for batch in minibatches(len(x), batch_size, generator):
            loss = F.cross_entropy(policy(x[batch]), y[batch])
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            total += loss.item() * len(batch)
        epoch_loss = total / len(x)
    policy.eval()
    return epoch_loss
