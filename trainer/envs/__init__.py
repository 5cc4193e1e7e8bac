"""Environments: importing this package registers every env with the registry and Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from trainer.envs import gridworld, island
from trainer.envs.registry import (
    builtin_spec,
    env_names,
    get_env_spec,
    paper_env_names,
    register_env,
    resolve_env,
)
from trainer.envs.spec import EnvSpec

DEFAULT_ENV = gridworld.SPEC.name
"""The env a run takes when none is named: the paper's GridWorld."""


def paper_blocker_env() -> str:
    """The paper world whose blocker table the paper gives (Island), the blocker study's default."""
    return next(name for name in paper_env_names() if builtin_spec(name).paper.blocker)


def make_env(name: str, **kwargs: object) -> gym.Env:
    """Builds an env through Gymnasium, so it carries the spec's time limit.

    Args:
        name: a built-in name (`gridworld`, `island`) or a Gymnasium id.
        **kwargs: passed to the env's constructor (e.g. `render_mode="rgb_array"`).
    """
    return gym.make(get_env_spec(name).gym_id, **kwargs)


__all__ = [
    "DEFAULT_ENV",
    "builtin_spec",
    "paper_blocker_env",
    "paper_env_names",
    "EnvSpec",
    "env_names",
    "get_env_spec",
    "gridworld",
    "island",
    "make_env",
    "register_env",
    "resolve_env",
]
