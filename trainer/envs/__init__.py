"""Environments: importing this package registers every env with the registry and Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from trainer.envs import gridworld, island
from trainer.envs.registry import EnvSpec, env_names, get_env_spec, register_env, resolve_env


def make_env(name: str, **kwargs: object) -> gym.Env:
    """Builds an env through Gymnasium, so it carries the spec's time limit.

    Args:
        name: a built-in name (`gridworld`, `island`) or a Gymnasium id.
        **kwargs: passed to the env's constructor (e.g. `render_mode="rgb_array"`).
    """
    return gym.make(get_env_spec(name).gym_id, **kwargs)


__all__ = [
    "EnvSpec",
    "env_names",
    "get_env_spec",
    "gridworld",
    "island",
    "make_env",
    "register_env",
    "resolve_env",
]
