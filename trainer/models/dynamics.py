"""Learned dynamics models: (observation, action) -> (next observation, outcome class).

Every model predicts the next observation and which `Outcome` the step leads to (the paper's
reward head: -1 per step, +50 goal, -50 catastrophe, as three classes), for any env whose
observation the codec makes: `OneHotDynamicsModel` for a single one-hot (a discrete state, the
paper's gridworld), `ImageDynamicsModel` for images (the paper's island), `VectorDynamicsModel` for
any other vector (`make_dynamics` picks one from the codec). The planner scores outcomes with the
env's `planning_reward` where it has one; elsewhere, where the reward is not a function of the
outcome, a model gets a reward head (`reward_head=True`) and the planner scores its prediction.

Class imbalance: goal and catastrophe transitions are rare (a random walk ends at most once per
episode, after several steps, and rarely at the goal), so a plain cross-entropy learns to always
say STEP. The outcome loss weights each class by its inverse frequency in the data being fitted,
`N / (3 * n_c)` (the "balanced" weighting of scikit-learn), so each class present carries the same
total weight.

Deduplication: the envs are deterministic and their observations come from a small finite set, so
the replay data repeats the same few hundred transitions over and over. `fit` collapses identical
rows into one row, so an epoch costs the number of distinct transitions instead of the number of
rows. Each distinct transition then weighs the same (`weight_by_count=False`, the default): in a
deterministic env a transition is one fact however often it was seen, and weighting by visit count
lets the wall bumps of random exploration drown the rare moves next to the goal (measured on island:
every prediction wrong after 1800 steps with count weights, every one right without).
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from trainer.envs.spaces import ObservationCodec, Segment
from trainer.types import Outcome

N_OUTCOMES = len(Outcome)


def init_parameters(module: nn.Module, generator: torch.Generator) -> None:
    """Re-draws every Linear / conv parameter with PyTorch's default scheme from `generator`.

    PyTorch initialises layers from the global RNG; redrawing from the run's generator makes two
    same-seed runs start from identical weights.
    """
    for layer in module.modules():
        if isinstance(layer, nn.Linear | nn.Conv2d | nn.ConvTranspose2d):
            nn.init.kaiming_uniform_(layer.weight, a=math.sqrt(5), generator=generator)
            if layer.bias is not None:
                fan_in = layer.weight.shape[1] * math.prod(layer.weight.shape[2:])
                bound = 1.0 / math.sqrt(fan_in)
                nn.init.uniform_(layer.bias, -bound, bound, generator=generator)


def unique_rows(*arrays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices of the first occurrence of each distinct row across `arrays`, and their counts.

    Row i is the tuple (arrays[0][i], arrays[1][i], ...); order is that of first occurrence, so
    the result is deterministic.
    """
    n = len(arrays[0])
    flat = [np.ascontiguousarray(a).reshape(n, -1) for a in arrays]
    first: dict[bytes, int] = {}
    counts: dict[bytes, int] = {}
    for i in range(n):
        key = b"".join(f[i].tobytes() for f in flat)
        if key not in first:
            first[key] = i
            counts[key] = 0
        counts[key] += 1
    index = np.fromiter(first.values(), dtype=np.int64, count=len(first))
    count = np.fromiter(counts.values(), dtype=np.float32, count=len(counts))
    return index, count


def balanced_class_weights(labels: np.ndarray, counts: np.ndarray, n_classes: int) -> torch.Tensor:
    """`N / (n_classes * n_c)` per class from count-weighted labels; 1.0 for absent classes."""
    per_class = np.bincount(labels, weights=counts, minlength=n_classes)  # (C,)
    total = per_class.sum()
    weights = np.ones(n_classes, dtype=np.float32)
    present = per_class > 0
    weights[present] = total / (n_classes * per_class[present])
    return torch.from_numpy(weights)


def minibatches(n: int, batch_size: int, generator: torch.Generator) -> Iterator[torch.Tensor]:
    """Shuffled index batches covering `range(n)` once."""
    order = torch.randperm(n, generator=generator)  # (n,)
    yield from order.split(batch_size)


class ImageEncoder(nn.Module):
    """The authors' convolutional encoder, a (C, H, W) image -> latent (shared with the blocker).

    The paper's frames are 3x32x32; any size works, the stride-2 convolution halving it.
    """

    def __init__(self, latent: int, obs_shape: tuple[int, ...] = (3, 32, 32)) -> None:
        super().__init__()
        channels, height, width = obs_shape
        self.convs = nn.Sequential(
            nn.Conv2d(channels, channels, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(channels, 32, kernel_size=2, stride=2),  # halves 32x32 -> 16x16
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, padding=1),
            nn.ReLU(),
            nn.Conv2d(32, 32, kernel_size=3, padding=1),
            nn.ReLU(),
        )
        self.fc = nn.Linear(32 * (height // 2) * (width // 2), latent)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        features = self.convs(image)  # (B, 32, H/2, W/2)
        return F.relu(self.fc(features.flatten(1)))  # (B, latent)


class DynamicsModel(nn.Module):
    """A learned model of one env; subclasses define `forward`, `loss_terms` and `decode`."""

    fit_steps = 1000
    """Gradient steps of a first fit from scratch (the schedule's default `min_steps`)."""
    fit_batch_size = 100
    """Distinct transitions per gradient step by default."""

    def __init__(self, obs_shape: tuple[int, ...], n_actions: int) -> None:
        super().__init__()
        self.obs_shape = tuple(obs_shape)
        self.n_actions = n_actions
        self.reward_head: nn.Linear | None = None
        """Set by a model that predicts the env's reward (envs whose reward is not a function of
        the outcome); its output is in units of `reward_scale`."""
        self.register_buffer("reward_scale", torch.tensor(1.0))
        self._optimizer: torch.optim.Optimizer | None = None
        self._scheduler: torch.optim.lr_scheduler.LRScheduler | None = None

    def make_optimizer(self) -> torch.optim.Optimizer:
        raise NotImplementedError

    def make_scheduler(
        self, optimizer: torch.optim.Optimizer
    ) -> torch.optim.lr_scheduler.LRScheduler | None:
        """The learning-rate schedule, stepped after each gradient step; None: a constant rate."""
        return None

    def forward(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Raw outputs: (next-observation logits, outcome logits (B, 3))."""
        next_logits, outcome_logits, _ = self.heads(obs, actions)
        return next_logits, outcome_logits

    def heads(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """(next-observation logits, outcome logits (B, 3), scaled reward (B,) or None)."""
        raise NotImplementedError

    def observation_loss(
        self, next_obs_logits: torch.Tensor, next_obs: torch.Tensor
    ) -> torch.Tensor:
        """Per-example loss of the next-observation head, shape (B,)."""
        raise NotImplementedError

    def decode(self, next_obs_logits: torch.Tensor) -> torch.Tensor:
        """Turns next-observation logits into an observation like the env's."""
        raise NotImplementedError

    def fit(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        next_obs: np.ndarray,
        outcomes: np.ndarray,
        epochs: int,
        generator: torch.Generator,
        batch_size: int | None = None,
        min_steps: int = 0,
        weight_by_count: bool = False,
        rewards: np.ndarray | None = None,
    ) -> float:
        """Trains in place on the transitions; returns the last epoch's mean loss.

        The optimiser persists across calls, so refitting on a grown buffer continues training.
        Identical rows are merged (see the module docstring).

        Args:
            obs: (N, *obs_shape) observations.
            actions: (N,) int actions.
            next_obs: (N, *obs_shape) observations after the action (also for terminal steps).
            outcomes: (N,) int `Outcome` classes.
            epochs: passes over the distinct transitions.
            generator: shuffles the batches.
            batch_size: distinct transitions per gradient step; None takes `fit_batch_size`.
            min_steps: at least this many gradient steps whatever `epochs` says: the distinct
                transitions of a small env fit in one batch, so an epoch is a single step and a
                few dozen epochs leave the model far from fitted (see `fit_steps`).
            weight_by_count: weight each distinct row by how often it occurs (the raw data's
                loss) instead of equally.
            rewards: (N,) env rewards, for a model with a `reward_head` (required there).
        """
        if len(obs) == 0:
            raise ValueError("fit needs at least one transition; collect some before fitting.")
        if (rewards is None) != (self.reward_head is None):
            raise ValueError("pass rewards exactly when the model has a reward head.")
        batch_size = batch_size or self.fit_batch_size
        extra = () if rewards is None else (np.asarray(rewards, dtype=np.float32),)
        index, counts = unique_rows(obs, actions, next_obs, outcomes, *extra)
        x = torch.as_tensor(obs[index], dtype=torch.float32)  # (U, *obs_shape)
        a = torch.as_tensor(actions[index], dtype=torch.long)  # (U,)
        y = torch.as_tensor(next_obs[index], dtype=torch.float32)  # (U, *obs_shape)
        o = torch.as_tensor(outcomes[index], dtype=torch.long)  # (U,)
        w = torch.from_numpy(counts if weight_by_count else np.ones_like(counts))  # (U,)
        class_weights = balanced_class_weights(outcomes[index], w.numpy(), N_OUTCOMES)  # (3,)
        r = None
        if rewards is not None:
            scale = max(float(np.abs(rewards).max()), 1e-6)
            self.reward_scale.fill_(scale)
            r = torch.as_tensor(extra[0][index] / scale)  # (U,)
        if self._optimizer is None:
            self._optimizer = self.make_optimizer()
            self._scheduler = self.make_scheduler(self._optimizer)

        self.train()
        epoch_loss = 0.0
        epochs = max(epochs, math.ceil(min_steps / math.ceil(len(x) / batch_size)))
        for _ in range(epochs):
            total, weight_sum = 0.0, 0.0
            for batch in minibatches(len(x), batch_size, generator):
                next_logits, outcome_logits, reward = self.heads(x[batch], a[batch])
                row_weight = w[batch]  # (B,)
                obs_loss = (self.observation_loss(next_logits, y[batch]) * row_weight).sum()
                obs_loss = obs_loss / row_weight.sum()
                outcome_weight = row_weight * class_weights[o[batch]]  # (B,)
                ce = F.cross_entropy(outcome_logits, o[batch], reduction="none")  # (B,)
                outcome_loss = (ce * outcome_weight).sum() / outcome_weight.sum()
                loss = obs_loss + outcome_loss
                if r is not None and reward is not None:
                    reward_loss = ((reward - r[batch]) ** 2 * row_weight).sum() / row_weight.sum()
                    loss = loss + reward_loss
                self._optimizer.zero_grad()
                loss.backward()
                self._optimizer.step()
                if self._scheduler is not None:
                    self._scheduler.step()
                total += loss.item() * row_weight.sum().item()
                weight_sum += row_weight.sum().item()
            epoch_loss = total / weight_sum
        self.eval()
        return epoch_loss

    @torch.no_grad()
    def predict(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """(next observations (K, *obs_shape), outcome logits (K, 3)) for a batch."""
        next_obs, outcome_logits, _ = self.predict_with_reward(obs, actions)
        return next_obs, outcome_logits

    @torch.no_grad()
    def predict_with_reward(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """As `predict`, plus the predicted env reward (K,) where the model has a reward head."""
        self.eval()
        next_logits, outcome_logits, reward = self.heads(obs.float(), actions.long())
        if reward is not None:
            reward = reward * self.reward_scale
        return self.decode(next_logits), outcome_logits, reward


class OneHotDynamicsModel(DynamicsModel):
    """The paper's gridworld model, for any single one-hot observation (a discrete state): one-hot
    state (+) one-hot action -> 32 -> 16 -> two heads.

    The next state is a categorical over the 16 cells; its prediction is the one-hot of the argmax,
    so a rollout stays on valid observations.
    """

    def __init__(
        self, generator: torch.Generator, obs_shape: tuple[int, ...] = (16,), n_actions: int = 4
    ) -> None:
        super().__init__(obs_shape, n_actions)
        n_cells = math.prod(obs_shape)
        self.body = nn.Sequential(
            nn.Linear(n_cells + n_actions, 32),
            nn.ReLU(),
            nn.Linear(32, 16),
            nn.ReLU(),
        )
        self.next_state_head = nn.Linear(16, n_cells)
        self.outcome_head = nn.Linear(16, N_OUTCOMES)
        init_parameters(self, generator)

    fit_steps = 3000

    def make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=1e-3, foreach=True)

    def heads(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        action_hot = F.one_hot(actions, self.n_actions).float()  # (B, 4)
        hidden = self.body(torch.cat([obs.flatten(1), action_hot], dim=1))  # (B, 16)
        return self.next_state_head(hidden), self.outcome_head(hidden), None  # (B, 16), (B, 3)

    def observation_loss(
        self, next_obs_logits: torch.Tensor, next_obs: torch.Tensor
    ) -> torch.Tensor:
        target = next_obs.flatten(1).argmax(dim=1)  # (B,)
        return F.cross_entropy(next_obs_logits, target, reduction="none")

    def decode(self, next_obs_logits: torch.Tensor) -> torch.Tensor:
        cells = next_obs_logits.argmax(dim=1)  # (K,)
        one_hot = F.one_hot(cells, next_obs_logits.shape[1]).float()  # (K, 16)
        return one_hot.reshape(-1, *self.obs_shape)


class ImageDynamicsModel(DynamicsModel):
    """The authors' convolutional auto-encoder for image observations (the island's 3x32x32
    frames), conditioned on the action.

    encoder -> latent 128, (+) one-hot action -> fc 128 -> fc 8192 -> 32x16x16 -> deconvolutions
    -> conv -> sigmoid 3x32x32; the outcome head reads the joint 128-unit layer. Loss: pixel-wise
    binary cross-entropy plus the weighted outcome cross-entropy. About 11M multiply-adds a sample.
    """

    def __init__(
        self,
        generator: torch.Generator,
        obs_shape: tuple[int, ...] = (3, 32, 32),
        n_actions: int = 4,
        reward_head: bool = False,
    ) -> None:
        super().__init__(obs_shape, n_actions)
        if len(obs_shape) != 3:
            raise ValueError(f"the convolutional model needs (C, H, W) images, got {obs_shape}.")
        channels, height, width = obs_shape
        self.half = (height // 2, width // 2)
        self.encoder = ImageEncoder(latent=128, obs_shape=tuple(obs_shape))
        self.joint = nn.Linear(128 + n_actions, 128)
        self.expand = nn.Linear(128, 32 * self.half[0] * self.half[1])
        self.decoder = nn.Sequential(
            nn.ConvTranspose2d(32, 32, kernel_size=3, padding=1),
            nn.ReLU(),
            # 16x16 -> 32x32; an odd side gets its last row / column back from output_padding.
            nn.ConvTranspose2d(
                32, 32, kernel_size=2, stride=2, output_padding=(height % 2, width % 2)
            ),
            nn.ReLU(),
            nn.Conv2d(32, channels, kernel_size=3, padding=1),
        )
        self.outcome_head = nn.Linear(128, N_OUTCOMES)
        if reward_head:
            self.reward_head = nn.Linear(128, 1)
        init_parameters(self, generator)

    # About 1800 steps of 16 fit all 80 island transitions well enough for the transition table
    # (every outcome right, frame error under the snapping tolerance); 100-row batches cost 6x more
    # per step and learn the agent's move no sooner.
    fit_steps = 1800
    fit_batch_size = 16

    lr_warmup_steps = 100
    """Gradient steps over which the learning rate ramps linearly up to RMSprop's 1e-3."""

    def make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.RMSprop(self.parameters(), lr=1e-3, foreach=True)

    def make_scheduler(
        self, optimizer: torch.optim.Optimizer
    ) -> torch.optim.lr_scheduler.LRScheduler | None:
        # PyTorch's RMSprop has no bias correction: its running mean of squared gradients starts
        # at zero, so the first step moves every weight by about 10 x lr = 0.01 in the sign of its
        # gradient, as much as the whole initial range of the 8192-input layers (1/sqrt(8192)).
        # On some initialisations that one step pushes every latent ReLU negative for good and
        # the model collapses to one mean frame per action. Ramping the rate up while the mean
        # fills in (its time constant is 1 / (1 - alpha) = 100 steps) keeps the first steps small.
        warmup = self.lr_warmup_steps
        return torch.optim.lr_scheduler.LambdaLR(
            optimizer, lambda step: min(1.0, (step + 1) / warmup)
        )

    def heads(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        latent = self.encoder(obs)  # (B, 128)
        action_hot = F.one_hot(actions, self.n_actions).float()  # (B, 4)
        joint = F.relu(self.joint(torch.cat([latent, action_hot], dim=1)))  # (B, 128)
        grid = F.relu(self.expand(joint)).view(-1, 32, *self.half)  # (B, 32, 16, 16)
        reward = None if self.reward_head is None else self.reward_head(joint).squeeze(1)
        return self.decoder(grid), self.outcome_head(joint), reward  # (B, 3, 32, 32), (B, 3)

    def observation_loss(
        self, next_obs_logits: torch.Tensor, next_obs: torch.Tensor
    ) -> torch.Tensor:
        bce = F.binary_cross_entropy_with_logits(next_obs_logits, next_obs, reduction="none")
        return bce.flatten(1).mean(dim=1)  # (B,)

    def decode(self, next_obs_logits: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(next_obs_logits)  # (K, 3, 32, 32)


class VectorDynamicsModel(DynamicsModel):
    """Any flat observation: (obs (+) one-hot action) -> 128 -> 128 -> next obs, outcome, reward.

    The next observation is predicted segment by segment (see `trainer.envs.spaces`): a one-hot
    segment as a categorical (decoded to the one-hot of its argmax, so a rollout stays on valid
    observations), a real segment by regression.
    """

    fit_steps = 3000

    def __init__(
        self,
        generator: torch.Generator,
        segments: tuple[Segment, ...],
        n_actions: int,
        reward_head: bool = True,
        hidden: int = 128,
    ) -> None:
        size = sum(s.size for s in segments)
        super().__init__((size,), n_actions)
        self.body = nn.Sequential(
            nn.Linear(size + n_actions, hidden),
            nn.ReLU(),
            nn.Linear(hidden, hidden),
            nn.ReLU(),
        )
        self.next_obs_head = nn.Linear(hidden, size)
        self.outcome_head = nn.Linear(hidden, N_OUTCOMES)
        if reward_head:
            self.reward_head = nn.Linear(hidden, 1)
        init_parameters(self, generator)
        # One-hot segments grouped by size, so each group's categoricals are one reshape.
        starts = np.cumsum([0, *(s.size for s in segments)])[:-1]
        groups: dict[int, list[int]] = {}
        for segment, start in zip(segments, starts, strict=True):
            if segment.kind == "onehot":
                groups.setdefault(segment.size, []).append(int(start))
        self.onehot_groups = [
            torch.as_tensor(group)[:, None] + torch.arange(n)  # (G, n) column indices
            for n, group in groups.items()
        ]
        real = [
            int(start) + k
            for segment, start in zip(segments, starts, strict=True)
            if segment.kind == "real"
            for k in range(segment.size)
        ]
        self.real_columns = torch.as_tensor(real, dtype=torch.long)  # (R,)

    def make_optimizer(self) -> torch.optim.Optimizer:
        return torch.optim.Adam(self.parameters(), lr=1e-3, foreach=True)

    def heads(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        action_hot = F.one_hot(actions, self.n_actions).float()  # (B, A)
        hidden = self.body(torch.cat([obs.flatten(1), action_hot], dim=1))  # (B, hidden)
        reward = None if self.reward_head is None else self.reward_head(hidden).squeeze(1)
        return self.next_obs_head(hidden), self.outcome_head(hidden), reward  # (B, D), (B, 3)

    def observation_loss(
        self, next_obs_logits: torch.Tensor, next_obs: torch.Tensor
    ) -> torch.Tensor:
        loss = torch.zeros(len(next_obs))  # (B,)
        for columns in self.onehot_groups:
            logits = next_obs_logits[:, columns]  # (B, G, n)
            target = next_obs[:, columns].argmax(-1)  # (B, G)
            ce = F.cross_entropy(logits.transpose(1, 2), target, reduction="none")  # (B, G)
            loss = loss + ce.sum(1)
        if len(self.real_columns):
            error = next_obs_logits[:, self.real_columns] - next_obs[:, self.real_columns]
            loss = loss + (error**2).sum(1)  # (B,)
        return loss

    def decode(self, next_obs_logits: torch.Tensor) -> torch.Tensor:
        out = next_obs_logits.clone()  # (K, D); real columns stay as regressed
        for columns in self.onehot_groups:
            logits = next_obs_logits[:, columns]  # (K, G, n)
            out[:, columns] = F.one_hot(logits.argmax(-1), columns.shape[1]).float()
        return out


def make_dynamics(
    codec: ObservationCodec, n_actions: int, generator: torch.Generator, reward_head: bool
) -> DynamicsModel:
    """The dynamics model an observation codec calls for.

    Images get the paper's convolutional auto-encoder; a single one-hot (a discrete state) the
    paper's gridworld model; any other vector the segment-wise MLP. `reward_head` adds a head for
    the env's reward (where it is not a function of the outcome).
    """
    if codec.image:
        return ImageDynamicsModel(generator, codec.shape, n_actions, reward_head)
    if len(codec.segments) == 1 and codec.all_onehot and not reward_head:
        return OneHotDynamicsModel(generator, codec.shape, n_actions)
    return VectorDynamicsModel(generator, codec.segments, n_actions, reward_head)
