"""The head phase's hand-written steps leave bitwise the parameters autograd and Adam would."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from trainer.models.dynamics import minibatches
from trainer.models.head_steps import HeadSteps


def stack(sizes: list[int], seed: int) -> nn.Sequential:
    torch.manual_seed(seed)
    modules: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes, sizes[1:], strict=False)):
        modules += [nn.Linear(n_in, n_out)] + ([nn.ReLU()] if i < len(sizes) - 2 else [])
    return nn.Sequential(*modules)


def batch_data(rows: int, n_in: int, seed: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Inputs with a one-hot action at the end, 0/1 targets, and `Blocker.fit`'s row weights
    (counts, the positives weighted up)."""
    rng = np.random.default_rng(seed)
    x = rng.normal(size=(rows, n_in)).astype(np.float32)
    x[:, -4:] = 0
    x[np.arange(rows), n_in - 4 + rng.integers(0, 4, rows)] = 1
    y = torch.as_tensor((rng.random(rows) < 0.3).astype(np.float32))
    counts = torch.as_tensor(rng.integers(1, 5, rows))
    positives, negatives = float(counts[y == 1].sum()), float(counts[y == 0].sum())
    up = negatives / positives if positives and negatives else 1.0
    weight = counts * torch.where(y == 1, up, 1.0)
    return torch.as_tensor(x), y, weight


def train(layers: nn.Sequential, data: tuple, steps: int, by_hand: bool) -> list[torch.Tensor]:
    x, y, w = data
    generator = torch.Generator().manual_seed(7)
    if by_hand:
        head = HeadSteps(layers, lr=1e-2)
    else:
        optimizer = torch.optim.Adam(layers.parameters(), lr=1e-2, foreach=True)
    done = 0
    while done < steps:
        for rows in minibatches(len(y), 256, generator):
            if by_hand:
                head.step(x[rows], y[rows], w[rows])
            else:  # the library's way, as `Blocker.fit` did it
                bce = F.binary_cross_entropy_with_logits(
                    layers(x[rows]).squeeze(1), y[rows], reduction="none"
                )
                loss = (bce * w[rows]).sum() / w[rows].sum()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            done += 1
            if done == steps:
                break
    return [p.detach().clone() for p in layers.parameters()]


@pytest.mark.parametrize(
    ("sizes", "rows", "steps"),
    [
        ([68, 64, 1], 150, 300),  # FrozenLake8x8's MLP blocker, one batch a step
        ([68, 64, 1], 700, 60),  # several batches an epoch, the last one short
        ([24, 24, 24, 1], 90, 300),  # the CNN blocker's head on its frozen features
        ([9, 64, 1], 1, 20),  # a single label
    ],
)
def test_head_steps_are_bitwise_autograd_and_adam(sizes: list[int], rows: int, steps: int) -> None:
    data = batch_data(rows, sizes[0], seed=rows)
    library = train(stack(sizes, seed=rows), data, steps, by_hand=False)
    by_hand = train(stack(sizes, seed=rows), data, steps, by_hand=True)
    assert not torch.equal(library[0], stack(sizes, seed=rows)[0].weight)  # it trained
    for ours, theirs in zip(by_hand, library, strict=True):
        assert torch.equal(ours, theirs)


def test_head_steps_refuse_a_stack_they_do_not_know() -> None:
    with pytest.raises(ValueError, match="HeadSteps trains Linear"):
        HeadSteps(nn.Sequential(nn.Linear(4, 8), nn.Tanh(), nn.Linear(8, 1)), lr=1e-2)
    with pytest.raises(ValueError, match="ending in one output"):
        HeadSteps(nn.Sequential(nn.Linear(4, 2)), lr=1e-2)
