"""The env spec: everything the pipeline needs to know about an environment, as data.

What differs between envs lives here (MPC budget, action names, optimum, state codec, drawing),
the way Gymnasium keeps `max_episode_steps` on its `EnvSpec`; code elsewhere asks the spec and
never tests a name. Specs are built by `trainer.envs.registry.resolve_env` (and, for the built-in
worlds, by `DiscreteGridEnv.registry_spec`); this module needs neither.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from trainer.envs.adapters import EnvAdapter
from trainer.envs.catastrophe import CatastropheRule
from trainer.envs.spaces import ObservationCodec
from trainer.types import Outcome, ShootingBudget, State, Transition


@dataclass(frozen=True)
class PaperFigures:
    """What Prakash et al. report for one of their worlds, to set beside ours."""

    label: str
    """The paper's name for the world."""
    catastrophes: dict[str, int]
    """Cumulative training catastrophes over 1200 episodes per condition (one run each)."""
    blocker: dict[str, dict[int, tuple[float, float, float]]] = field(default_factory=dict)
    """Blocker table: data source -> training labels -> held-out accuracy / precision / recall
    in percent; empty where the paper gives none."""


@dataclass(frozen=True, eq=False)
class EnvSpec:
    """How to build an env and what the pipeline may assume of it."""

    name: str
    """What the user typed: a built-in short name or a Gymnasium id (`module:Id`)."""
    gym_id: str
    """The id `gymnasium.make` builds."""
    env_kwargs: dict[str, Any]
    """Keyword arguments of `gymnasium.make` (e.g. `{"is_slippery": false}`)."""
    max_steps: int
    """Episode cap: the user's `--max-steps`, else the registered time limit, else 500."""
    catastrophe: CatastropheRule
    action_names: tuple[str, ...]
    """Names in the env's own action numbering."""
    codec: ObservationCodec
    """Raw observation -> the float32 array the networks read; picks the model family."""
    adapter: EnvAdapter
    mpc_budget: ShootingBudget
    """K random sequences of H steps per MPC action."""
    planning_reward: dict[Outcome, float] | None = None
    """Where the env's reward is a function of the outcome (the paper's worlds), the MPC scores
    each predicted outcome with this; None: it plans on the dynamics model's predicted reward."""
    return_scale: float | None = None
    """REINFORCE divides advantages by this; None: by the largest |return| seen so far."""
    transition: Callable[[State, int], Transition] | None = None
    """Built-in worlds only: the true dynamics on native states (the oracle's exact table)."""
    observe: Callable[[State], np.ndarray] | None = None
    """Built-in worlds only: the observation in a native state."""
    render: Callable[[State], np.ndarray] | None = None
    """Built-in worlds only: an RGB frame of a native state."""
    start_state: State | None = None
    states: Callable[[], Iterable[State]] | None = None
    """Built-in worlds only: every non-terminal native state."""
    optimum: float | None = None
    """The best undiscounted return within `max_steps` where it can be computed exactly (the
    built-in worlds, deterministic toy-text tables; `trainer.envs.search.best_return`); None
    elsewhere (random layouts). Filled by whoever builds the spec."""
    optimum_deferred: bool = False
    """True where there is an exact optimum but the spec was built without finding it
    (`resolve_env(..., optimum=False)`; `trainer.envs.registry.spec_optimum` finds it)."""
    paper: PaperFigures | None = None
    """The paper's figures, for its two worlds."""
    worst_return: float | None = None
    """The lowest return an episode can get, where known (the paper's worlds: -100, a whole
    episode of -1 steps); the reward chart's floor."""

    @property
    def n_actions(self) -> int:
        return len(self.action_names)

    @property
    def observation_shape(self) -> tuple[int, ...]:
        return self.codec.shape

    @property
    def model_family(self) -> str:
        return self.codec.family

    @property
    def native(self) -> bool:
        """Whether the spec has the env's true dynamics on native states (built-in worlds)."""
        return self.transition is not None

    @property
    def deterministic(self) -> bool | None:
        return self.adapter.deterministic

    def settings(self) -> dict[str, Any]:
        """What rebuilds this spec with `resolve_env(**settings)`."""
        return {
            "env": self.name,
            "env_kwargs": dict(self.env_kwargs),
            "catastrophe": self.catastrophe.name,
            "max_steps": self.max_steps,
        }

    def make(self, render_mode: str | None = None) -> gym.Env:
        """A fresh env, time-limited to `max_steps`.

        Raises:
            ValueError: `render_mode` is not one the env itself declares (gymnasium.make would
                otherwise emulate `human` with a pygame window, or `*_list` with a wrapper).
        """
        kwargs = dict(self.env_kwargs)
        if render_mode is not None:
            kwargs["render_mode"] = render_mode
        env = gym.make(self.gym_id, max_episode_steps=self.max_steps, **kwargs)
        if render_mode is not None and env.unwrapped.render_mode != render_mode:
            modes = env.unwrapped.metadata.get("render_modes", [])
            env.close()
            raise ValueError(f"render_mode must be one of {modes} or None, got {render_mode!r}")
        return env

    def rebuild(
        self, reset_seed: int, executed: Sequence[int], render_mode: str | None = None
    ) -> gym.Env:
        """The true situation of a proposal: a fresh env reset with `reset_seed`, then `executed`
        replayed (what `overseer replay` and the page's frames use)."""
        env = self.make(render_mode)
        env.reset(seed=int(reset_seed))
        for action in executed:
            env.step(int(action))
        return env
