"""Random-shooting model-predictive control on a learned dynamics model.

Each real step, `RandomShootingMPC.first_action_scores` samples K random action sequences of length
H, rolls all K forward together on the model (one batched `step_fn` call per horizon step), adds the
env's `planning_reward` of each predicted outcome, and stops a sequence's accrual after its first
predicted GOAL or CATASTROPHE. A first action scores the best total of the sequences that start with
it. First actions are stratified (sequence k starts with action k mod n_actions), so every action
gets K / n_actions samples and a score. `choose` then takes the argmax among the actions the
overseer has not blocked, breaking ties at random.

Outcomes are the argmax of the model's outcome logits, not their expected reward: a rollout then
follows one definite predicted future, whose terminal step ends it, and a tabulated model
(`ModelTable`) stores one outcome per (node, action).

The paper's worlds' budgets (on their `EnvSpec.mpc_budget`), from exact counts on the true
dynamics (every sequence enumerated from the start state, 4 actions):
- gridworld: shortest path 6 moves, so H must be at least 6 to see the goal. Of the 4^5 = 1024
  continuations after the right first move (DOWN), 2 follow a shortest path: p = 1/512 per
  sequence. With K = 4096 (1024 per first action) a sequence scoring the optimal 45 is sampled with
  probability 1 - (1 - 1/512)^1024 = 0.86 at the start, and nearer states are far easier
  (p = 1/4^(d-1) per shortest path at distance d). H = 8 leaves room for one detour: the chance that
  some sampled sequence reaches the goal at all rises to 1 - (1 - 0.0056)^1024 = 0.997. A batched
  step of the 1.5k-parameter MLP on 4096 states takes about a millisecond.
- island: shortest path 4 moves; after DOWN, 3 of the 64 continuations are optimal (p = 0.047).
  K = 1024, H = 6: the optimal 47 is found with probability 1 - (1 - 0.047)^256 > 0.9999 at the
  start.
  The CNN is never run inside the rollout (see `ModelTable.snapping`), so K is nearly free.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from trainer.models.dynamics import DynamicsModel
from trainer.planning.tabulated import ModelTable, as_float_tensor, first_of_each, predict_pairs
from trainer.types import Outcome

StepFn = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, ...]]
"""(states (K, *state_shape), actions (K,) long) -> (next states, outcomes (K,) long), plus the
predicted env rewards (K,) when the planner scores the model's reward instead of outcomes."""

Encoder = Callable[[np.ndarray], torch.Tensor]
"""A real observation -> the planner's state for it (shape `state_shape`)."""


class RandomShootingMPC:
    """Scores each first action by the best of K random H-step rollouts on a model."""

    def __init__(
        self,
        step_fn: StepFn,
        n_actions: int,
        planning_reward: dict[Outcome, float] | None,
        horizon: int,
        n_sequences: int,
        generator: np.random.Generator | torch.Generator,
        encode: Encoder | None = None,
        catastrophe_penalty: float = 0.0,
        table: ModelTable | None = None,
    ) -> None:
        """
        Args:
            step_fn: the model, batched (see `StepFn`).
            n_actions: size of the discrete action space.
            planning_reward: reward of each predicted outcome; every `Outcome` must be present.
                None: score the model's predicted reward (`step_fn` returns it), plus
                `catastrophe_penalty` on a predicted catastrophe.
            horizon: H, steps per sequence.
            n_sequences: K, sequences per call; at least `n_actions` so each first action is tried.
            generator: draws the sequences.
            encode: maps a real observation to the state `step_fn` takes; the default is the
                observation itself as a float tensor (a `ModelTable` passes its `encode`).
            table: the `ModelTable` that `step_fn` and `encode` are of, if any (`forbid`).
        """
        if n_sequences < n_actions:
            raise ValueError(
                f"n_sequences={n_sequences} is below n_actions={n_actions}; "
                "use at least one sequence per first action."
            )
        if horizon < 1:
            raise ValueError(f"horizon must be at least 1, got {horizon}.")
        missing = [o.name for o in Outcome if planning_reward and o not in planning_reward]
        if missing:
            raise ValueError(f"planning_reward lacks {', '.join(missing)}; give every Outcome.")
        self.step_fn = step_fn
        self.n_actions = n_actions
        self.horizon = horizon
        self.n_sequences = n_sequences
        self.generator = generator
        self.encode = encode or as_float_tensor
        self.reward = (
            None
            if planning_reward is None
            else torch.tensor([float(planning_reward[o]) for o in Outcome])  # (3,)
        )
        self.catastrophe_penalty = catastrophe_penalty
        self.table = table
        self.best_sequences = np.zeros((n_actions, horizon), dtype=np.int64)
        """After a call: for each first action, the best sequence sampled (the planned path)."""

    def forbid(self, obs: np.ndarray, action: int) -> None:
        """A move the overseer blocked in a real observation: a catastrophe in every rollout
        from now on (`ModelTable.forbid`). On the raw model (no table) there is no row to
        mark, and this does nothing."""
        if self.table is not None:
            self.table.forbid(int(self.table.encode(obs)), int(action))

    def sample_sequences(self) -> torch.Tensor:
        """(K, H) actions; column 0 cycles through the actions, the rest are uniform."""
        k, h, n = self.n_sequences, self.horizon, self.n_actions
        first = torch.arange(k) % n  # (K,)
        if isinstance(self.generator, torch.Generator):
            rest = torch.randint(0, n, (k, h - 1), generator=self.generator)  # (K, H-1)
        else:
            rest = torch.from_numpy(self.generator.integers(0, n, size=(k, h - 1)))  # (K, H-1)
        return torch.cat([first[:, None], rest.long()], dim=1)  # (K, H)

    def first_action_scores(self, obs: np.ndarray) -> np.ndarray:
        """The best predicted return of the sampled sequences starting with each action.

        Args:
            obs: the current real observation.

        Returns:
            (n_actions,) float64 scores; -inf for an action with no sequence (cannot happen with
            n_sequences >= n_actions, kept for safety).
        """
        sequences = self.sample_sequences()  # (K, H)
        state = self.encode(obs)
        states = state.unsqueeze(0).expand(self.n_sequences, *state.shape)  # (K, *state_shape)
        total = torch.zeros(self.n_sequences)  # (K,)
        alive = torch.ones(self.n_sequences, dtype=torch.bool)  # (K,)
        with torch.no_grad():
            for t in range(self.horizon):
                states, outcomes, *predicted = self.step_fn(states, sequences[:, t])
                if self.reward is not None:
                    step_reward = self.reward[outcomes]  # (K,)
                else:
                    catastrophe = outcomes == Outcome.CATASTROPHE
                    step_reward = predicted[0] + self.catastrophe_penalty * catastrophe  # (K,)
                total += torch.where(alive, step_reward, 0.0)  # (K,)
                alive &= outcomes == Outcome.STEP
                if not alive.any():
                    break

        scores = np.full(self.n_actions, -np.inf)
        first = sequences[:, 0]  # (K,)
        for action in range(self.n_actions):
            members = torch.nonzero(first == action).squeeze(1)  # (K / n_actions,)
            if len(members) == 0:
                continue
            best = members[total[members].argmax()]
            scores[action] = float(total[best])
            self.best_sequences[action] = sequences[best].numpy()
        return scores


def choose(scores: np.ndarray, excluded: set[int], rng: np.random.Generator) -> int | None:
    """The best-scoring action not in `excluded`, ties broken uniformly; None if all excluded."""
    allowed = [a for a in range(len(scores)) if a not in excluded]
    if not allowed:
        return None
    best = max(scores[a] for a in allowed)
    tied = [a for a in allowed if scores[a] == best]
    return int(tied[rng.integers(len(tied))])


def model_step_fn(model: DynamicsModel) -> StepFn:
    """A step function that runs the dynamics model on the whole batch at every horizon step
    (with its predicted reward where the model has a reward head): a `ModelTable` that lives one
    batch, on the rows themselves instead of nodes."""

    def step(states: torch.Tensor, actions: torch.Tensor) -> tuple[torch.Tensor, ...]:
        if model.reward_head is None:
            next_obs, outcomes, _ = predict_pairs(model, states, actions)  # (K, *obs), (K,)
            return next_obs, outcomes
        # Rollouts in a discrete world crowd into a few states: run the model once per distinct
        # (state, action) row (a Minigrid view has ~1000 inputs, so K rows would cost ~0.1 s).
        # Rows are told apart by a random projection (float64: equal rows, equal keys; distinct
        # one-hot rows collide with probability ~0), far cheaper than sorting whole rows.
        flat = states.flatten(1)  # (K, D)
        keys = flat.double() @ weights(flat.shape[1]) + actions.double() * 1e6  # (K,)
        first, inverse = first_of_each(keys)  # (U,), (K,)
        next_obs, outcomes, reward = predict_pairs(
            model, flat[first].view(-1, *states.shape[1:]), actions[first]
        )
        assert reward is not None
        return next_obs[inverse], outcomes[inverse], reward[inverse]  # (K, *obs), (K,), (K,)

    projections: dict[int, torch.Tensor] = {}

    def weights(size: int) -> torch.Tensor:
        if size not in projections:
            # A fixed generator: the projection must not draw from the run's random streams.
            fixed = torch.Generator().manual_seed(size)
            projections[size] = torch.rand(size, generator=fixed, dtype=torch.float64) + 0.5
        return projections[size]

    return step
