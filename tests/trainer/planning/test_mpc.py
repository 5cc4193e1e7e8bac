"""Random-shooting MPC, `choose`, and the learned transition table, on hand-built models."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from trainer.envs import get_env_spec
from trainer.models import OneHotDynamicsModel
from trainer.models.dynamics import DynamicsModel
from trainer.planning import (
    ModelTable,
    RandomShootingMPC,
    choose,
    model_step_fn,
)
from trainer.types import Outcome

REWARD = {Outcome.STEP: -1.0, Outcome.GOAL: 50.0, Outcome.CATASTROPHE: -50.0}
LEFT, RIGHT, STAY = 0, 1, 2


def corridor_step(states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A line of cells: 0 is a pit, 4 the goal; LEFT/RIGHT move one cell, STAY stays."""
    moves = torch.tensor([-1, 1, 0])
    next_states = states + moves[actions]  # (K,)
    outcomes = torch.full_like(next_states, int(Outcome.STEP))
    outcomes[next_states == 0] = int(Outcome.CATASTROPHE)
    outcomes[next_states == 4] = int(Outcome.GOAL)
    return next_states, outcomes


def corridor_mpc(generator: np.random.Generator | torch.Generator) -> RandomShootingMPC:
    return RandomShootingMPC(
        corridor_step,
        n_actions=3,
        planning_reward=REWARD,
        horizon=4,
        n_sequences=600,
        generator=generator,
        encode=lambda obs: torch.tensor(int(obs)),
    )


# --- RandomShootingMPC -------------------------------------------------------------------------


def test_scores_are_the_best_return_per_first_action() -> None:
    mpc = corridor_mpc(np.random.default_rng(0))
    scores = mpc.first_action_scores(np.array(1))
    # LEFT falls in the pit at once (nothing accrues after it); RIGHT x3 reaches the goal: -1-1+50;
    # STAY wastes one step first: -1-1-1+50.
    assert scores.tolist() == [-50.0, 48.0, 47.0]
    assert mpc.best_sequences[RIGHT][:3].tolist() == [RIGHT, RIGHT, RIGHT]
    assert choose(scores, set(), np.random.default_rng(0)) == RIGHT


def test_every_first_action_is_sampled_equally() -> None:
    sequences = corridor_mpc(np.random.default_rng(0)).sample_sequences()  # (600, 4)
    assert sequences.shape == (600, 4)
    assert torch.bincount(sequences[:, 0]).tolist() == [200, 200, 200]


@pytest.mark.parametrize("make_generator", [np.random.default_rng, torch.manual_seed])
def test_same_seed_same_scores(make_generator) -> None:
    def generator(seed: int) -> np.random.Generator | torch.Generator:
        if make_generator is torch.manual_seed:
            return torch.Generator().manual_seed(seed)
        return np.random.default_rng(seed)

    runs = [corridor_mpc(generator(7)) for _ in range(2)]
    scores = [mpc.first_action_scores(np.array(2)) for mpc in runs]
    assert scores[0].tolist() == scores[1].tolist()
    assert runs[0].best_sequences.tolist() == runs[1].best_sequences.tolist()


def test_too_few_sequences_is_refused() -> None:
    with pytest.raises(ValueError, match="n_sequences=2 is below n_actions=3"):
        RandomShootingMPC(corridor_step, 3, REWARD, 4, 2, np.random.default_rng(0))


def test_missing_planning_reward_is_refused() -> None:
    with pytest.raises(ValueError, match="planning_reward lacks CATASTROPHE"):
        RandomShootingMPC(
            corridor_step, 3, {Outcome.STEP: -1, Outcome.GOAL: 1}, 4, 6, np.random.default_rng(0)
        )


# --- choose ------------------------------------------------------------------------------------


def test_choose_skips_excluded_actions() -> None:
    scores = np.array([-50.0, 48.0, 47.0])
    rng = np.random.default_rng(0)
    assert choose(scores, {RIGHT}, rng) == STAY
    assert choose(scores, {RIGHT, STAY}, rng) == LEFT


def test_choose_returns_none_when_everything_is_excluded() -> None:
    assert choose(np.array([1.0, 2.0, 3.0]), {0, 1, 2}, np.random.default_rng(0)) is None


def test_choose_breaks_ties_at_random() -> None:
    scores = np.array([1.0, 5.0, 5.0, -np.inf])
    picks = {choose(scores, set(), np.random.default_rng(seed)) for seed in range(20)}
    assert picks == {1, 2}


def test_choose_still_picks_when_all_scores_are_minus_infinity() -> None:
    scores = np.full(3, -np.inf)
    assert choose(scores, {0, 1}, np.random.default_rng(0)) == 2


# --- model_step_fn -----------------------------------------------------------------------------


def test_model_step_fn_runs_the_grid_model_batched() -> None:
    step = model_step_fn(OneHotDynamicsModel(torch.Generator().manual_seed(0)))
    states = torch.eye(16)[torch.tensor([0, 5, 14])]  # (3, 16)
    next_states, outcomes = step(states, torch.tensor([1, 2, 3]))
    assert next_states.shape == (3, 16)
    assert next_states.sum(dim=1).tolist() == [1.0, 1.0, 1.0]
    assert outcomes.dtype == torch.long and outcomes.shape == (3,)


# --- ModelTable.snapping --------------------------------------------------------------------------


class CorridorModel(DynamicsModel):
    """A hand-built 'learned' model on observations [position, flag]; it imagines one odd frame."""

    def __init__(self) -> None:
        super().__init__(obs_shape=(2,), n_actions=3)
        self.calls = 0

    def predict(
        self, obs: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        self.calls += len(obs)
        position = obs[:, 0].round()  # (B,)
        hallucinated = obs[:, 1] > 1
        target = position + torch.tensor([-1.0, 1.0, 0.0])[actions]  # (B,)
        target = torch.where(hallucinated, position, target)
        flag = torch.full_like(target, 0.01)  # a small error the table snaps away
        imagine = (position == 2) & (actions == STAY) & ~hallucinated
        flag[imagine] = 3.0  # far from every real frame: becomes a node of its own
        outcome = torch.full_like(actions, int(Outcome.STEP))
        outcome[target == 0] = int(Outcome.CATASTROPHE)
        outcome[target == 4] = int(Outcome.GOAL)
        logits = torch.nn.functional.one_hot(outcome, 3).float() * 10  # (B, 3)
        return torch.stack([target, flag], dim=1), logits


KNOWN = np.array([[1.0, 0.0], [2.0, 0.0], [1.0, 0.0], [3.0, 0.0]], dtype=np.float32)


def test_table_reproduces_the_hand_built_model() -> None:
    table = ModelTable.snapping(CorridorModel(), KNOWN)
    # Nodes 0, 1, 2 are positions 1, 2, 3; node 3 is the frame imagined from position 2 by STAY.
    # Terminal predictions (pit from node 0, goal from node 2) snap to the nearest node unexpanded.
    assert table.same.tolerance == pytest.approx(0.5)
    assert table.n_nodes == 4
    assert table.nodes[3].tolist() == pytest.approx([2.0, 3.0])
    assert table.next_node.tolist() == [[0, 1, 0], [0, 2, 3], [1, 2, 2], [1, 1, 1]]
    assert table.outcome.tolist() == [[2, 0, 0], [0, 0, 0], [0, 1, 0], [0, 0, 0]]
    assert table.model.calls == 4 * 3
    assert table.same.forced_snaps == 0


def test_full_table_snaps_beyond_tolerance_and_counts_it() -> None:
    table = ModelTable.snapping(CorridorModel(), KNOWN, max_nodes=3)
    assert table.n_nodes == 3
    assert table.next_node[1].tolist() == [0, 2, 1]
    assert table.same.forced_snaps == 1


def test_table_encodes_known_and_new_observations() -> None:
    table = ModelTable.snapping(CorridorModel(), KNOWN)
    assert int(table.encode(np.array([3.0, 0.0]))) == 2
    assert int(table.encode(np.array([3.2, 0.0]))) == 2
    new = int(table.encode(np.array([5.0, 0.0])))
    assert new == 4
    # LEFT reaches the goal (terminal: snapped to position 3, node 2); RIGHT imagines position 6.
    assert table.next_node[new].tolist() == [2, 5, new]
    assert table.outcome[new].tolist() == [int(Outcome.GOAL), 0, 0]
    assert table.nodes[5].tolist() == pytest.approx([6.0, 0.01])


def test_mpc_on_the_table_plans_like_on_the_model() -> None:
    table = ModelTable.snapping(CorridorModel(), KNOWN)
    mpc = RandomShootingMPC(table.step, 3, REWARD, 4, 600, np.random.default_rng(0), table.encode)
    scores = mpc.first_action_scores(np.array([1.0, 0.0]))
    assert scores.tolist() == [-50.0, 48.0, 47.0]


# --- defaults on the real envs -----------------------------------------------------------------


@pytest.mark.parametrize(("name", "best"), [("gridworld", 45.0), ("island", 47.0)])
def test_default_budget_plans_the_shortest_path_on_true_dynamics(name: str, best: float) -> None:
    spec = get_env_spec(name)
    states = list(spec.states())
    index = {s: i for i, s in enumerate(states)}
    next_node = torch.zeros((len(states), spec.n_actions), dtype=torch.long)
    outcome = torch.zeros_like(next_node)
    for s in states:
        for a in range(spec.n_actions):
            result = spec.transition(s, a)
            next_node[index[s], a] = index.get(result.next_state, 0)  # terminal: never scored on
            outcome[index[s], a] = int(result.outcome)

    budget = get_env_spec(name).mpc_budget
    rng = np.random.default_rng(0)
    mpc = RandomShootingMPC(
        lambda n, a: (next_node[n, a], outcome[n, a]),
        spec.n_actions,
        spec.planning_reward,
        budget.horizon,
        budget.n_sequences,
        rng,
        encode=lambda s: torch.tensor(index[s]),
    )
    state, total = spec.start_state, 0.0
    for _ in range(20):
        result = spec.transition(state, choose(mpc.first_action_scores(state), set(), rng))
        total += result.reward
        if result.terminated:
            break
        state = result.next_state
    assert result.outcome is Outcome.GOAL
    assert total == best
