"""A registry of env specs: everything the pipeline needs to know about an environment.

Adding an env: write a `gymnasium.Env` with a native discrete state and a pure `transition`
function, then `register_env(EnvSpec(...))`. The pipeline, the oracle and the tests use only the
spec.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Literal

import gymnasium as gym
import numpy as np

from trainer.errors import UnknownChoiceError
from trainer.types import Outcome, State, Transition

ModelFamily = Literal["mlp", "cnn"]


@dataclass(frozen=True)
class EnvSpec:
    """How to build an env and what the pipeline may assume of it."""

    name: str
    """Short name used on the command line and in the API (`gridworld`, `island`)."""
    gym_id: str
    """The id it is registered under with Gymnasium."""
    make: Callable[..., gym.Env]
    """Builds the env; keyword arguments go to its constructor (e.g. `render_mode`)."""
    transition: Callable[[State, int], Transition]
    """The true dynamics on native states; the oracle and the tests read it, never the agent."""
    observe: Callable[[State], np.ndarray]
    """The observation the agent sees in a native state."""
    render: Callable[[State], np.ndarray]
    """An RGB frame (H, W, 3) uint8 of a native state, larger than the observation, for people."""
    start_state: State
    states: Callable[[], Iterable[State]]
    """Every non-terminal native state (reachable or not)."""
    action_names: tuple[str, ...]
    """Names in the env's own action numbering."""
    model_family: ModelFamily
    """Which network family fits its observations: `mlp` for vectors, `cnn` for images."""
    max_steps: int
    """The registered time limit."""
    planning_reward: dict[Outcome, float] = field(default_factory=dict)
    """Reward the MPC scores each predicted outcome with (catastrophes are penalised even where the
    env's own reward does not, so the planner never prefers ending an episode in a hole)."""

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return tuple(self.observe(self.start_state).shape)


_REGISTRY: dict[str, EnvSpec] = {}


def register_env(spec: EnvSpec) -> EnvSpec:
    """Adds a spec to the registry (and to Gymnasium's, under `spec.gym_id`)."""
    _REGISTRY[spec.name] = spec
    if spec.gym_id not in gym.registry:
        gym.register(id=spec.gym_id, entry_point=spec.make, max_episode_steps=spec.max_steps)
    return spec


def env_names() -> list[str]:
    return sorted(_REGISTRY)


def get_env_spec(name: str) -> EnvSpec:
    """The spec registered under `name`; raises `UnknownChoiceError` listing the choices."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownChoiceError("env", name, env_names()) from None
