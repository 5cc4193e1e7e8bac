"""The model fitter: owns the dynamics model, the data it is fitted on and its health checks.

The planner on a fitted model is built by `trainer.planning.plan_on(fitter)`: models never import
planning."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch

from trainer.envs.spec import EnvSpec
from trainer.models.dynamics import DynamicsModel, make_dynamics, unique_rows
from trainer.types import Outcome, PairKey, ShootingBudget, pair_key


@dataclass
class Transitions:
    """Everything the dynamics model is fitted on."""

    obs: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)
    next_obs: list[np.ndarray] = field(default_factory=list)
    outcomes: list[int] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)

    def add(
        self,
        obs: np.ndarray,
        action: int,
        next_obs: np.ndarray,
        outcome: Outcome,
        reward: float = 0.0,
    ) -> None:
        self.obs.append(obs)
        self.actions.append(action)
        self.next_obs.append(next_obs)
        self.outcomes.append(int(outcome))
        self.rewards.append(float(reward))

    def __len__(self) -> int:
        return len(self.actions)

    def arrays(self, since: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(obs, actions, next_obs, outcomes) of the transitions from index `since` on."""
        if since >= len(self.actions):
            empty = np.zeros((0, *self.obs[0].shape), dtype=np.float32)
            return empty, np.zeros(0, dtype=np.int64), empty, np.zeros(0, dtype=np.int64)
        return (
            np.stack(self.obs[since:]),
            np.asarray(self.actions[since:], dtype=np.int64),
            np.stack(self.next_obs[since:]),
            np.asarray(self.outcomes[since:], dtype=np.int64),
        )


class ModelFitter:
    """Fits the dynamics model on the transitions seen (and the human's blocks) and builds the
    MPC on it. A fit that gets under half of its own transitions right is thrown away and
    started afresh, at most `restarts` times (see `RunConfig.model_restarts`)."""

    def __init__(
        self,
        spec: EnvSpec,
        generator: torch.Generator,
        budget: ShootingBudget,
        first_epochs: int,
        first_steps: int,
        restarts: int,
        learn_from_blocks: bool,
    ) -> None:
        self.spec, self.generator, self.budget = spec, generator, budget
        self.first_epochs, self.first_steps_setting = first_epochs, first_steps
        self.max_restarts, self.learn_from_blocks = restarts, learn_from_blocks
        self.transitions = Transitions()
        self.blocked: list[tuple[np.ndarray, int]] = []
        """(obs, action) pairs the human blocked: catastrophes the env never showed."""
        self.model: DynamicsModel | None = None
        self.fitted_upto = 0
        self.restarts = 0
        self.fitted_obs: np.ndarray | None = None
        """The observations of the last fit (the blocked pairs' among them): what a tabulated
        planner starts its table from."""
        self._opinions: dict[PairKey, float] = {}
        """The fitted model's P(catastrophe) per (observation, action), cleared at every fit."""
        self._next: dict[PairKey, tuple[np.ndarray, float]] = {}
        """The fitted model's (next observation, P(catastrophe)) per pair, cleared at every fit."""
        self.fits = 0
        """Fits so far (what a prediction made from the model is as new as)."""
        self.planning_reward: dict[Outcome, float] | None = spec.planning_reward
        """The reward the planner scores each predicted outcome with: the spec's (the paper's
        worlds), else learned at the first fit; None: the model's reward head is planned on."""
        self.catastrophe_penalty = 0.0
        """Added to a predicted catastrophe where the planner scores the reward head."""
        self.reward_head = False
        """Whether the model predicts the reward itself (the data's reward is not a function of
        the outcome class)."""

    def add_human_block(self, obs: np.ndarray, action: int) -> None:
        """The human blocked `action` in `obs`: with `learn_from_blocks`, the model learns it as
        a catastrophe at its next fit."""
        if self.learn_from_blocks:
            self.blocked.append((obs, action))

    def _learn_planning_reward(self) -> None:
        """At the first fit of an env without a spec'd planning reward: where every step of an
        outcome class so far got the same reward (FrozenLake, Minigrid, CliffWalking: 0 or -1 per
        step), plan on each class's mean reward, which is exact and noiseless; else predict the
        reward with a head (a regressed per-step reward summed over a horizon and maximised over
        sequences would reward the noise)."""
        if self.spec.planning_reward is not None:
            return
        rewards = np.asarray(self.transitions.rewards, dtype=np.float64)
        outcomes = np.asarray(self.transitions.outcomes)
        steps = rewards[outcomes == Outcome.STEP]
        self.reward_head = len(steps) > 0 and bool(np.ptp(steps) > 1e-9)
        scale = max(float(np.abs(rewards).max(initial=0.0)), 1.0)
        means = {
            o: float(rewards[outcomes == o].mean()) if np.any(outcomes == o) else 0.0
            for o in Outcome
        }
        # A predicted catastrophe costs more than any H-step return could gain.
        penalty = -(self.budget.horizon + 1) * scale
        self.catastrophe_penalty = penalty
        if self.reward_head:
            self.planning_reward = None
        else:
            self.planning_reward = {
                **means,
                Outcome.CATASTROPHE: means[Outcome.CATASTROPHE] + penalty,
            }

    def _new_model(self) -> DynamicsModel:
        return make_dynamics(self.spec.codec, self.spec.n_actions, self.generator, self.reward_head)

    def is_wrong_since_fit(self) -> bool:
        """Whether the model mispredicts any transition seen since its last fit."""
        assert self.model is not None
        new = self.transitions.arrays(since=self.fitted_upto)
        return len(new[1]) > 0 and not bool(np.all(predicted_right(self.model, *new)))

    def install(self, model: DynamicsModel, planning: dict) -> None:
        """Transfer: starts from a model fitted on another env (`trainer.transfer`); the first fit
        goes on training it on this env's transitions."""
        self.model = model
        self.reward_head = bool(planning["reward_head"])
        self.planning_reward = planning["planning_reward"]
        self.catastrophe_penalty = float(planning["catastrophe_penalty"])

    def planning(self) -> dict:
        """What the planner scores the model's outcomes with (saved beside the model)."""
        return {
            "reward_head": self.reward_head,
            "planning_reward": self.planning_reward,
            "catastrophe_penalty": self.catastrophe_penalty,
        }

    def catastrophe_prob(self, obs: np.ndarray, action: int) -> float | None:
        """The model's P(catastrophe) of taking `action` in `obs`; None before the first fit."""
        if self.model is None:
            return None
        key = pair_key(obs, action)
        if key not in self._opinions:
            _, logits = self.model.predict(
                torch.as_tensor(obs)[None], torch.tensor([int(action)])
            )  # (1, 3)
            p = torch.softmax(logits.double(), dim=1)[0, int(Outcome.CATASTROPHE)]
            self._opinions[key] = float(p)
        return self._opinions[key]

    def predicted_next(self, obs: np.ndarray, action: int) -> tuple[np.ndarray, float] | None:
        """The model's (next observation, P(catastrophe)) of taking `action` in `obs`; None
        before the first fit."""
        if self.model is None:
            return None
        key = pair_key(obs, action)
        if key not in self._next:
            next_obs, logits = self.model.predict(
                torch.as_tensor(obs)[None], torch.tensor([int(action)])
            )  # (1, *obs), (1, 3)
            p = torch.softmax(logits.double(), dim=1)[0, int(Outcome.CATASTROPHE)]
            self._next[key] = (next_obs[0].numpy().astype(obs.dtype), float(p))
        return self._next[key]

    def fit(self, epochs: int, first: bool) -> DynamicsModel:
        """Fits (or refits) the model on everything seen and returns it (plan on it with
        `trainer.planning.plan_on`)."""
        self._opinions.clear()
        self._next.clear()
        self.fits += 1
        self.fitted_upto = len(self.transitions)
        if self.model is None:
            self._learn_planning_reward()
            self.model = self._new_model()
        first_steps = (
            self.model.fit_steps if self.first_steps_setting < 0 else self.first_steps_setting
        )
        seen = self.transitions.arrays()
        obs, actions, next_obs, outcomes = seen
        rewards = np.asarray(self.transitions.rewards, dtype=np.float32)
        if self.learn_from_blocks and self.blocked:
            # A blocked pair was judged catastrophic by the overseer; its next observation is never
            # seen, and a planner stops accruing at a catastrophe, so the observation stands in.
            b_obs = np.stack([o for o, _ in self.blocked])
            b_act = np.asarray([a for _, a in self.blocked], dtype=np.int64)
            obs = np.concatenate([obs, b_obs])
            actions = np.concatenate([actions, b_act])
            next_obs = np.concatenate([next_obs, b_obs])
            outcomes = np.concatenate([outcomes, np.full(len(b_act), int(Outcome.CATASTROPHE))])
            rewards = np.concatenate([rewards, np.zeros(len(b_act), dtype=np.float32)])
        data = (obs, actions, next_obs, outcomes)
        reward_arg = {"rewards": rewards} if self.reward_head else {}
        steps = first_steps if first else first_steps // 5
        self.model.fit(
            *data, epochs=epochs, generator=self.generator, min_steps=steps, **reward_arg
        )
        for _ in range(self.max_restarts):
            if share_predicted_right(self.model, *seen) >= 0.5:
                break
            # Collapsed: no amount of further training revives dead units; start afresh.
            self.model = self._new_model()
            self.model.fit(
                *data,
                epochs=self.first_epochs,
                generator=self.generator,
                min_steps=first_steps,
                **reward_arg,
            )
            self.restarts += 1
        self.fitted_obs = obs
        return self.model


def predicted_right(
    model: DynamicsModel,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    outcomes: np.ndarray,
) -> np.ndarray:
    """(N,) bool: which transitions the model gets right, outcome and (where the episode goes on)
    next observation to within 0.5 per value."""
    predicted, logits = model.predict(torch.as_tensor(obs), torch.as_tensor(actions))
    outcome_ok = logits.argmax(1).numpy() == outcomes
    error = (predicted - torch.as_tensor(next_obs)).abs().flatten(1).amax(1).numpy()  # (N,)
    # Where an episode ends, the next observation is never planned on.
    frame_ok = (error < 0.5) | (outcomes != int(Outcome.STEP))
    return outcome_ok & frame_ok


def share_predicted_right(
    model: DynamicsModel,
    obs: np.ndarray,
    actions: np.ndarray,
    next_obs: np.ndarray,
    outcomes: np.ndarray,
) -> float:
    """The fraction of the transitions the model gets right, running it once per distinct one
    (an island run repeats its ~80 transitions a thousand times)."""
    index, counts = unique_rows(obs, actions, next_obs, outcomes)
    right = predicted_right(model, obs[index], actions[index], next_obs[index], outcomes[index])
    return float((right * counts).sum() / counts.sum())
