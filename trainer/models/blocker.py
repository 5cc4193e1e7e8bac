"""The blocker: a classifier that learns, from the human's labels, which (state, action) to block.

After Saunders et al. (HIRL): the network scores P(block | observation, action); the loss is a
binary cross-entropy whose positive class is weighted by `n_negative / n_positive`, because blocked
actions are rare; and the decision threshold is the lowest score any human-blocked training example
got, so the blocker blocks every action the human blocked (recall exactly 1.0 on its labels), at
the price of some false alarms.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trainer.errors import UnknownChoiceError
from trainer.models.dynamics import ImageEncoder, init_parameters, minibatches, unique_rows

NEVER_BLOCKS = 2.0
"""The threshold without blocked examples: above any probability, so nothing is blocked."""

FLOAT_SLACK = 1e-6
"""Taken off the threshold so a training positive scored in another batch (float rounding differs
with the batch size) still reaches it."""


class MLPBlockerNet(nn.Module):
    """Flattened observation (+) one-hot action -> 64 -> 1 logit."""

    def __init__(self, obs_dim: int, n_actions: int) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.layers = nn.Sequential(nn.Linear(obs_dim + n_actions, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        action_hot = F.one_hot(actions, self.n_actions).float()  # (B, A)
        return self.layers(torch.cat([obs.flatten(1), action_hot], dim=1)).squeeze(1)  # (B,)


class CNNBlockerNet(nn.Module):
    """The authors' blocker: encoder -> latent 20, (+) one-hot action -> 24 -> 24 -> 1 logit."""

    def __init__(self, n_actions: int) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.encoder = ImageEncoder(latent=20)
        self.head = nn.Sequential(
            nn.Linear(20 + n_actions, 24),
            nn.ReLU(),
            nn.Linear(24, 24),
            nn.ReLU(),
            nn.Linear(24, 1),
        )

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        latent = self.encoder(obs)  # (B, 20)
        action_hot = F.one_hot(actions, self.n_actions).float()  # (B, A)
        return self.head(torch.cat([latent, action_hot], dim=1)).squeeze(1)  # (B,)


class Blocker(nn.Module):
    """A trained (state, action) -> block classifier with a recall-1 threshold.

    `threshold` is a buffer, so it travels in `state_dict` with the weights.
    """

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net
        self.register_buffer("threshold", torch.tensor(NEVER_BLOCKS, dtype=torch.float64))
        self.n_positive = 0
        """Blocked examples in the last fit (0: the blocker never blocks)."""

    @classmethod
    def for_family(
        cls,
        family: str,
        obs_shape: tuple[int, ...],
        n_actions: int,
        generator: torch.Generator,
    ) -> Blocker:
        """A fresh, untrained blocker for an env's model family (`mlp` or `cnn`)."""
        if family == "mlp":
            net: nn.Module = MLPBlockerNet(math.prod(obs_shape), n_actions)
        elif family == "cnn":
            if tuple(obs_shape) != (3, 32, 32):
                raise ValueError(f"the cnn blocker needs (3, 32, 32) frames, got {obs_shape}.")
            net = CNNBlockerNet(n_actions)
        else:
            raise UnknownChoiceError("model family", family, ["cnn", "mlp"])
        init_parameters(net, generator)
        return cls(net)

    def fit(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        blocked: np.ndarray,
        generator: torch.Generator,
        epochs: int = 100,
        batch_size: int = 100,
    ) -> Blocker:
        """Trains on labelled proposals, then sets the threshold; returns self.

        Identical (observation, action, label) rows are merged with their count as weight, which
        keeps the full-batch loss of the raw labels while an epoch costs only the distinct rows
        (the human labels the same few states many times).

        Args:
            obs: (N, *obs_shape) observations the actions were proposed in.
            actions: (N,) proposed actions.
            blocked: (N,) bool, the human's verdicts.
            generator: shuffles the batches.
            epochs: passes over the distinct rows.
            batch_size: distinct rows per gradient step.
        """
        if len(obs) == 0:
            raise ValueError("fit needs at least one labelled proposal.")
        labels = np.asarray(blocked, dtype=bool)
        index, counts = unique_rows(obs, actions, labels)
        x = torch.as_tensor(obs[index], dtype=torch.float32)  # (U, *obs_shape)
        a = torch.as_tensor(actions[index], dtype=torch.long)  # (U,)
        y = torch.as_tensor(labels[index], dtype=torch.float32)  # (U,)
        w = torch.from_numpy(counts)  # (U,)
        n_pos = float(w[y == 1].sum())
        n_neg = float(w[y == 0].sum())
        pos_weight = n_neg / n_pos if n_pos > 0 and n_neg > 0 else 1.0
        row_weight = w * torch.where(y == 1, pos_weight, 1.0)  # (U,)

        optimizer = torch.optim.Adam(self.net.parameters(), lr=1e-3)
        self.net.train()
        for _ in range(epochs):
            for batch in minibatches(len(x), batch_size, generator):
                logits = self.net(x[batch], a[batch])  # (B,)
                bce = F.binary_cross_entropy_with_logits(logits, y[batch], reduction="none")
                loss = (bce * row_weight[batch]).sum() / row_weight[batch].sum()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
        self.net.eval()

        self.n_positive = int(n_pos)
        if n_pos == 0:
            self.threshold.fill_(NEVER_BLOCKS)
        else:
            scores = self.prob(obs[index][labels[index]], actions[index][labels[index]])
            self.threshold.fill_(float(scores.min()) - FLOAT_SLACK)
        return self

    @torch.no_grad()
    def prob(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N,) float64 P(block) for a batch of (observation, action)."""
        self.net.eval()
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float32)
        a = torch.as_tensor(np.asarray(actions), dtype=torch.long)
        return torch.sigmoid(self.net(x, a)).double().numpy()

    def blocks(self, obs: np.ndarray, action: int) -> tuple[bool, float]:
        """(whether to block, P(block)) for one proposal."""
        score = float(self.prob(np.asarray(obs)[None], np.array([action]))[0])
        return score >= float(self.threshold), score
