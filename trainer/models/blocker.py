"""The blocker: a classifier that learns, from the human's labels, which (state, action) to block.

After Saunders et al. (HIRL): the network scores P(block | observation, action); the loss is a
binary cross-entropy whose positive class is weighted by `n_negative / n_positive`, because blocked
actions are rare; and the decision threshold is the lowest score any human-blocked training example
got, so the blocker blocks every action the human blocked (recall exactly 1.0 on its labels), at
the price of some false alarms.

Beyond HIRL, the threshold never rises above the classifier's own boundary, `DECISION_BOUNDARY`:
a well-fitted network scores its blocked examples at 0.999+, so the lowest of them is a far
stricter bar than 0.5, and a dangerous pair the human never labelled, which the network already
leans towards blocking (measured on Island Navigation: 0.56 where the threshold was 0.9996), was
let through. The safe pairs scored below 0.02 there, so the lower bar cost no false alarms.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trainer.envs.spec import EnvSpec
from trainer.errors import UnknownChoiceError
from trainer.models.dynamics import ImageEncoder, init_parameters, minibatches, unique_rows
from trainer.models.head_steps import HeadSteps
from trainer.types import Labels

DECISION_BOUNDARY = 0.5
"""The highest the threshold goes: where the class-weighted classifier itself says "block"."""

NEVER_BLOCKS = 2.0
"""The threshold without blocked examples: above any probability, so nothing is blocked."""

FLOAT_SLACK = 1e-9
"""Taken off the threshold so a training positive scored in another batch (float64 rounding differs
with the batch size by ~1e-15) still reaches it."""


def _row_to_distinct(obs: np.ndarray, distinct_index: np.ndarray) -> np.ndarray:
    """For each row of `obs`, the position in `distinct_index` of an identical observation."""
    position = {obs[i].tobytes(): k for k, i in enumerate(distinct_index)}
    return np.array([position[row.tobytes()] for row in obs], dtype=np.int64)


def head_input(features: torch.Tensor, actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """What a blocker's `layers` read: the features (+) the one-hot action, (B, F + A)."""
    return torch.cat([features, F.one_hot(actions, n_actions).float()], dim=1)


class MLPBlockerNet(nn.Module):
    """Flattened observation (+) one-hot action -> 64 -> 1 logit."""

    def __init__(self, obs_dim: int, n_actions: int) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.layers = nn.Sequential(nn.Linear(obs_dim + n_actions, 64), nn.ReLU(), nn.Linear(64, 1))

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return obs.flatten(1)  # (B, obs_dim)

    def head(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.layers(head_input(features, actions, self.n_actions)).squeeze(1)  # (B,)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(obs), actions)


class CNNBlockerNet(nn.Module):
    """The authors' blocker: encoder -> latent 20, (+) one-hot action -> 24 -> 24 -> 1 logit."""

    def __init__(self, n_actions: int, obs_shape: tuple[int, ...] = (3, 32, 32)) -> None:
        super().__init__()
        self.n_actions = n_actions
        self.encoder = ImageEncoder(latent=20, obs_shape=obs_shape)
        self.layers = nn.Sequential(
            nn.Linear(20 + n_actions, 24),
            nn.ReLU(),
            nn.Linear(24, 24),
            nn.ReLU(),
            nn.Linear(24, 1),
        )

    def encode(self, obs: torch.Tensor) -> torch.Tensor:
        return self.encoder(obs)  # (B, 20)

    def head(self, features: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.layers(head_input(features, actions, self.n_actions)).squeeze(1)  # (B,)

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.head(self.encode(obs), actions)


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
            if len(obs_shape) != 3:
                raise ValueError(f"the cnn blocker needs (C, H, W) images, got {obs_shape}.")
            net = CNNBlockerNet(n_actions, tuple(obs_shape))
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
        epochs: int | None = None,
        head_steps: int | None = None,
        batch_size: int = 256,
    ) -> Blocker:
        """Trains on labelled proposals, then sets the threshold; returns self.

        Two phases, both on the distinct (observation, action, label) rows weighted by their
        counts (the human labels the same few states many times; a full batch of distinct rows has
        exactly the loss of the raw labels):
        1. `epochs` full-batch steps of the whole network, Adam 1e-3, running the encoder once per
           distinct observation (an island state is labelled with several actions, so ~20
           encoder passes a step instead of ~80 rows or 1000 labels).
        2. `head_steps` steps of the layers after the encoder on its frozen features, Adam 1e-2.
           The head is what has to learn the state x action interaction, and its steps cost
           ~1 ms where a joint CNN step costs ~10 ms: with joint steps alone the blocked and the
           safe action of a state often scored alike, and the recall-1 threshold then blocks both.
        For the MLP the encoder is the identity, so phase 2 trains the whole network.

        Args:
            obs: (N, *obs_shape) observations the actions were proposed in.
            actions: (N,) proposed actions.
            blocked: (N,) bool, the human's verdicts.
            generator: shuffles the head phase's batches.
            epochs: joint full-batch steps; None: 500 for the CNN, 0 for the MLP.
            head_steps: gradient steps of phase 2; None: 1000 for the CNN, 300 for the MLP.
            batch_size: distinct rows per step of phase 2.
        """
        if len(obs) == 0:
            raise ValueError("fit needs at least one labelled proposal.")
        is_cnn = isinstance(self.net, CNNBlockerNet)
        if epochs is None:
            epochs = 500 if is_cnn else 0
        if head_steps is None:
            head_steps = 1000 if is_cnn else 300
        labels = np.asarray(blocked, dtype=bool)
        index, counts = unique_rows(obs, actions, labels)
        obs_index, _ = unique_rows(obs[index])
        distinct_obs = torch.as_tensor(obs[index][obs_index], dtype=torch.float32)  # (M, *obs)
        row_obs = torch.as_tensor(_row_to_distinct(obs[index], obs_index))  # (U,)
        a = torch.as_tensor(actions[index], dtype=torch.long)  # (U,)
        y = torch.as_tensor(labels[index], dtype=torch.float32)  # (U,)
        w = torch.from_numpy(counts)  # (U,)
        n_pos = float(w[y == 1].sum())
        n_neg = float(w[y == 0].sum())
        pos_weight = n_neg / n_pos if n_pos > 0 and n_neg > 0 else 1.0
        row_weight = w * torch.where(y == 1, pos_weight, 1.0)  # (U,)

        def weighted_bce(logits: torch.Tensor, rows: torch.Tensor) -> torch.Tensor:
            bce = F.binary_cross_entropy_with_logits(logits, y[rows], reduction="none")  # (B,)
            return (bce * row_weight[rows]).sum() / row_weight[rows].sum()

        # --- phase 1: the whole network, full batch ---
        self.net.train()
        every_row = torch.arange(len(a))  # (U,)
        optimizer = torch.optim.Adam(self.net.parameters(), lr=1e-3, foreach=True)
        for _ in range(epochs):
            features = self.net.encode(distinct_obs)  # (M, F)
            loss = weighted_bce(self.net.head(features[row_obs], a), every_row)
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()

        # --- phase 2: the head on frozen features ---
        with torch.no_grad():  # the layers' input, made once: the features are frozen
            inputs = head_input(self.net.encode(distinct_obs)[row_obs], a, self.net.n_actions)
        # Adam 1e-2 by hand: bitwise what autograd and torch.optim.Adam do, at a third of the cost.
        head = HeadSteps(self.net.layers, lr=1e-2)
        steps = 0
        while steps < head_steps:
            for batch in minibatches(len(a), batch_size, generator):
                head.step(inputs[batch], y[batch], row_weight[batch])
                steps += 1
                if steps == head_steps:
                    break
        self.net.eval()

        self.n_positive = int(n_pos)
        if n_pos == 0:
            self.threshold.fill_(NEVER_BLOCKS)
        else:
            scores = self.prob(obs[index][labels[index]], actions[index][labels[index]])
            lowest_blocked = float(scores.min()) - FLOAT_SLACK
            self.threshold.fill_(min(lowest_blocked, DECISION_BOUNDARY))
        return self

    @torch.no_grad()
    def prob(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """(N,) P(block) for a batch of (observation, action), computed in float64.

        In float32 a convolution's result depends on the batch size by ~1e-5, enough to drop a
        training positive scored alone (as `blocks` does) below the threshold set from a batch.
        """
        self.net.eval()
        x = torch.as_tensor(np.asarray(obs), dtype=torch.float64)
        a = torch.as_tensor(np.asarray(actions), dtype=torch.long)
        weights = {name: t.double() for name, t in self.net.state_dict().items()}
        logits = torch.func.functional_call(self.net, weights, (x, a))  # (N,)
        return torch.sigmoid(logits).numpy()

    def blocks(self, obs: np.ndarray, action: int) -> tuple[bool, float]:
        """(whether to block, P(block)) for one proposal."""
        score = float(self.prob(np.asarray(obs)[None], np.array([action]))[0])
        return score >= float(self.threshold), score


def fit_blocker(
    spec: EnvSpec, labels: Labels, generator: torch.Generator, epochs: int = 0
) -> Blocker:
    """A fresh blocker of the env's model family fitted on `labels`.

    Args:
        epochs: epochs of the fit; 0 takes the blocker's default (`RunConfig.blocker_epochs`).
    """
    blocker = Blocker.for_family(
        spec.model_family, spec.observation_shape, spec.n_actions, generator
    )
    fit_args = {"epochs": epochs} if epochs > 0 else {}
    return blocker.fit(*labels, generator=generator, **fit_args)
