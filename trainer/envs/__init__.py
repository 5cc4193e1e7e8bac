"""Environments: importing this package registers every env with the registry and Gymnasium."""

from __future__ import annotations

import gymnasium as gym

from trainer.envs import gridworld, island
from trainer.envs.registry import EnvSpec, env_names, get_env_spec, register_env


def make_env(name: str, **kwargs: object) -> gym.Env:
    """Builds a registered env through Gymnasium, so it carries the registered `TimeLimit`.

    `spec.make(...)` builds the bare env (no time limit); use this for episodes.

    Args:
        name: a registered env name (`gridworld`, `island`).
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
]
