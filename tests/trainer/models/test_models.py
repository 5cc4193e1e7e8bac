"""Dynamics models, the blocker and the policy, on tiny hand-built data."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.errors import UnknownChoiceError
from trainer.models import (
    Blocker,
    ImageDynamicsModel,
    OneHotDynamicsModel,
    behaviour_clone,
    make_dynamics,
    make_policy,
)
from trainer.models.blocker import DECISION_BOUNDARY, FLOAT_SLACK, NEVER_BLOCKS
from trainer.models.dynamics import balanced_class_weights, unique_rows
from trainer.types import Outcome

LAKE = ["SFFF", "FHFH", "FFFH", "HFFG"]
MOVES = {0: (0, -1), 1: (1, 0), 2: (0, 1), 3: (-1, 0)}  # LEFT, DOWN, RIGHT, UP


def lake_transitions() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every (cell, action) of the deterministic 4x4 FrozenLake from a non-terminal cell."""
    obs, actions, next_obs, outcomes = [], [], [], []
    eye = np.eye(16, dtype=np.float32)
    for cell in range(16):
        row, col = divmod(cell, 4)
        if LAKE[row][col] in "HG":
            continue
        for action, (dr, dc) in MOVES.items():
            r, c = min(max(row + dr, 0), 3), min(max(col + dc, 0), 3)
            tile = LAKE[r][c]
            outcome = {"H": Outcome.CATASTROPHE, "G": Outcome.GOAL}.get(tile, Outcome.STEP)
            obs.append(eye[cell])
            actions.append(action)
            next_obs.append(eye[r * 4 + c])
            outcomes.append(int(outcome))
    return np.array(obs), np.array(actions), np.array(next_obs), np.array(outcomes)


def seeded(seed: int = 0) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


# --- helpers -----------------------------------------------------------------------------------


def test_unique_rows_merges_duplicates_in_first_seen_order() -> None:
    obs = np.array([[1, 0], [0, 1], [1, 0], [1, 0]])
    actions = np.array([2, 2, 2, 3])
    index, counts = unique_rows(obs, actions)
    assert index.tolist() == [0, 1, 3]
    assert counts.tolist() == [2.0, 1.0, 1.0]


def test_balanced_class_weights_give_each_present_class_equal_mass() -> None:
    weights = balanced_class_weights(np.array([0, 1]), np.array([8.0, 2.0]), 3)
    assert weights.tolist() == pytest.approx([10 / 24, 10 / 6, 1.0])


# --- dynamics ----------------------------------------------------------------------------------


def test_grid_dynamics_learns_every_lake_transition() -> None:
    obs, actions, next_obs, outcomes = lake_transitions()
    model = OneHotDynamicsModel(seeded())
    loss = model.fit(obs, actions, next_obs, outcomes, epochs=600, generator=seeded(1))
    predicted, logits = model.predict(torch.tensor(obs), torch.tensor(actions))
    assert loss < 0.05
    assert predicted.numpy().tolist() == next_obs.tolist()
    assert logits.argmax(dim=1).tolist() == outcomes.tolist()


def test_grid_dynamics_same_seed_same_weights() -> None:
    obs, actions, next_obs, outcomes = lake_transitions()
    models = [OneHotDynamicsModel(seeded(3)) for _ in range(2)]
    losses = [
        m.fit(obs, actions, next_obs, outcomes, epochs=5, generator=seeded(4)) for m in models
    ]
    assert losses[0] == losses[1]
    for a, b in zip(models[0].state_dict().values(), models[1].state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_grid_dynamics_fit_without_data_says_so() -> None:
    empty = np.zeros((0, 16), dtype=np.float32)
    none = np.zeros(0, dtype=np.int64)
    with pytest.raises(ValueError, match="fit needs at least one transition"):
        OneHotDynamicsModel(seeded()).fit(empty, none, empty, none, epochs=1, generator=seeded())


def test_island_dynamics_shapes_and_learning_on_two_frames() -> None:
    rng = np.random.default_rng(0)
    frames = rng.random((2, 3, 32, 32)).round().astype(np.float32)
    obs, next_obs = frames[[0, 1]], frames[[1, 0]]
    actions, outcomes = np.array([3, 1]), np.array([Outcome.STEP, Outcome.CATASTROPHE])
    model = ImageDynamicsModel(seeded())
    first = model.fit(obs, actions, next_obs, outcomes, epochs=1, generator=seeded(1))
    last = model.fit(obs, actions, next_obs, outcomes, epochs=160, generator=seeded(1))
    predicted, logits = model.predict(torch.tensor(obs), torch.tensor(actions))
    assert predicted.shape == (2, 3, 32, 32)
    assert logits.shape == (2, 3)
    assert last < first
    assert logits.argmax(dim=1).tolist() == outcomes.tolist()
    assert float(((predicted > 0.5).float() - torch.tensor(next_obs)).abs().mean()) < 0.05


def test_island_dynamics_first_step_is_small() -> None:
    # Without the warm-up RMSprop's first step moves each weight by 10 x lr = 1e-2, enough to kill
    # every latent ReLU on some seeds; the ramp makes it lr / 100 x 10 = 1e-4.
    rng = np.random.default_rng(0)
    frames = rng.random((2, 3, 32, 32)).round().astype(np.float32)
    model = ImageDynamicsModel(seeded())
    before = torch.nn.utils.parameters_to_vector(model.parameters()).detach().clone()
    model.fit(frames, np.array([3, 1]), frames[[1, 0]], np.array([0, 2]), 1, seeded(1))
    after = torch.nn.utils.parameters_to_vector(model.parameters()).detach()
    moved = float((after - before).abs().max())
    assert moved == pytest.approx(1e-4, rel=1e-2)


def test_make_dynamics_follows_the_codec() -> None:
    from gymnasium import spaces

    from trainer.envs.spaces import make_codec, one_hot_codec
    from trainer.models.dynamics import ImageDynamicsModel, VectorDynamicsModel

    assert type(make_dynamics(one_hot_codec(16), 4, seeded(), False)) is OneHotDynamicsModel
    assert type(make_dynamics(one_hot_codec(16), 4, seeded(), True)) is VectorDynamicsModel
    image = make_codec(spaces.Box(0, 255, (10, 14, 3), np.uint8))
    model = make_dynamics(image, 3, seeded(), True)
    assert type(model) is ImageDynamicsModel
    frames, _, reward = model.heads(torch.zeros(2, 3, 10, 14), torch.tensor([0, 2]))
    assert frames.shape == (2, 3, 10, 14)
    assert reward is not None and reward.shape == (2,)


# --- blocker -----------------------------------------------------------------------------------


def grid_labels() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Labels like the oracle's: block exactly the moves into a hole, each seen several times."""
    obs, actions, _, outcomes = lake_transitions()
    blocked = outcomes == Outcome.CATASTROPHE
    return np.tile(obs, (3, 1)), np.tile(actions, 3), np.tile(blocked, 3)


def test_mlp_blocker_recall_is_one_on_its_labels() -> None:
    obs, actions, blocked = grid_labels()
    blocker = Blocker.for_family("mlp", (16,), 4, seeded()).fit(
        obs, actions, blocked, generator=seeded(1), epochs=20
    )
    scores = blocker.prob(obs, actions)
    expected = min(scores[blocked].min() - FLOAT_SLACK, DECISION_BOUNDARY)
    assert float(blocker.threshold) == pytest.approx(expected)
    assert blocker.n_positive == 27
    decisions = [blocker.blocks(o, int(a)) for o, a in zip(obs, actions, strict=True)]
    assert [d for (d, _), b in zip(decisions, blocked, strict=True) if b] == [True] * 27
    assert [d for d, _ in decisions] == (scores >= float(blocker.threshold)).tolist()
    assert [s for _, s in decisions] == pytest.approx(scores.tolist(), abs=1e-6)


def test_blocker_threshold_never_above_the_decision_boundary() -> None:
    """Fitted well, every blocked example scores near 1: the bar stays at 0.5, not at 0.99+."""
    obs, actions, blocked = grid_labels()
    blocker = Blocker.for_family("mlp", (16,), 4, seeded()).fit(
        obs, actions, blocked, generator=seeded(1), head_steps=2000
    )
    scores = blocker.prob(obs, actions)
    assert scores[blocked].min() > 0.9
    assert float(blocker.threshold) == DECISION_BOUNDARY
    assert [blocker.blocks(o, int(a))[0] for o, a in zip(obs, actions, strict=True)] == (
        scores >= DECISION_BOUNDARY
    ).tolist()


def test_blocker_without_positives_never_blocks() -> None:
    obs, actions, _ = grid_labels()
    blocker = Blocker.for_family("mlp", (16,), 4, seeded()).fit(
        obs, actions, np.zeros(len(obs), dtype=bool), generator=seeded(1), epochs=2
    )
    assert float(blocker.threshold) == NEVER_BLOCKS
    assert blocker.n_positive == 0
    assert not any(blocker.blocks(o, int(a))[0] for o, a in zip(obs, actions, strict=True))


def test_cnn_blocker_recall_is_one_on_its_labels() -> None:
    rng = np.random.default_rng(0)
    obs = rng.random((12, 3, 32, 32)).astype(np.float32)
    actions = rng.integers(0, 4, size=12)
    blocked = np.array([True, False, False, False] * 3)
    blocker = Blocker.for_family("cnn", (3, 32, 32), 4, seeded()).fit(
        obs, actions, blocked, generator=seeded(1), epochs=5
    )
    decisions = [blocker.blocks(o, int(a))[0] for o, a in zip(obs, actions, strict=True)]
    assert [d for d, b in zip(decisions, blocked, strict=True) if b] == [True, True, True]


def test_blocker_same_seed_same_scores() -> None:
    obs, actions, blocked = grid_labels()
    scores = [
        Blocker.for_family("mlp", (16,), 4, seeded(5))
        .fit(obs, actions, blocked, generator=seeded(6), epochs=3)
        .prob(obs, actions)
        for _ in range(2)
    ]
    assert scores[0].tolist() == scores[1].tolist()


def test_blocker_threshold_travels_in_state_dict() -> None:
    obs, actions, blocked = grid_labels()
    trained = Blocker.for_family("mlp", (16,), 4, seeded()).fit(
        obs, actions, blocked, generator=seeded(1), epochs=2
    )
    fresh = Blocker.for_family("mlp", (16,), 4, seeded(9))
    fresh.load_state_dict(trained.state_dict())
    assert float(fresh.threshold) == float(trained.threshold)


def test_blocker_unknown_family() -> None:
    with pytest.raises(UnknownChoiceError, match="unknown model family 'tree'"):
        Blocker.for_family("tree", (16,), 4, seeded())


# --- policy ------------------------------------------------------------------------------------


def test_mlp_policy_clones_the_labelled_actions() -> None:
    obs = np.eye(16, dtype=np.float32)
    actions = np.arange(16) % 4
    policy = make_policy("mlp", (16,), 4, seeded())
    loss = behaviour_clone(policy, obs, actions, epochs=100, generator=seeded(1), lr=1e-2)
    with torch.no_grad():
        logits = policy(torch.tensor(obs))  # (16, 4)
    assert logits.argmax(dim=1).tolist() == actions.tolist()
    assert loss < 0.1


def test_cnn_policy_clones_the_labelled_actions() -> None:
    obs = np.random.default_rng(0).random((8, 3, 32, 32)).astype(np.float32)
    actions = np.arange(8) % 4
    policy = make_policy("cnn", (3, 32, 32), 4, seeded())
    behaviour_clone(policy, obs, actions, epochs=30, generator=seeded(1), lr=1e-2)
    with torch.no_grad():
        logits = policy(torch.tensor(obs))  # (8, 4)
    assert logits.argmax(dim=1).tolist() == actions.tolist()


def test_policy_same_seed_same_weights() -> None:
    policies = [make_policy("cnn", (3, 32, 32), 4, seeded(2)) for _ in range(2)]
    for a, b in zip(policies[0].parameters(), policies[1].parameters(), strict=True):
        assert torch.equal(a, b)
