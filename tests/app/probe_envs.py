"""Envs that go past a probe's limits, and a rule, for the server's tests of new runs.

Only a probe's child process imports this module (`probe_envs:probe/Hog-v0`); a test allows it
with `Settings(env_modules=["probe_envs"])`.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
from gymnasium import spaces

HOG_BYTES = 4 * 2**30
"""What `Hog` takes on construction: 4 GiB, twice the probe's default limit."""


class Still(gym.Env):
    """One cell, two actions, nothing ever happens; episodes end after one step."""

    def __init__(self) -> None:
        self.action_space = spaces.Discrete(2)
        self.observation_space = spaces.Discrete(1)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return 0, {}

    def step(self, action: int):
        return 0, 0.0, True, False, {}


class Hog(Still):
    """Takes `HOG_BYTES` when built (zeroed lazily, so it costs nothing where nothing limits it)."""

    def __init__(self) -> None:
        super().__init__()
        self.ballast = np.zeros(HOG_BYTES, np.uint8)


class Sleeper(Still):
    """Takes a minute to build."""

    def __init__(self) -> None:
        super().__init__()
        time.sleep(60)


def never(obs, action, reward, terminated, truncated, info) -> bool:  # noqa: ANN001
    """A catastrophe rule `probe_envs:never`: no step is one."""
    return False


gym.register("probe/Still-v0", entry_point=Still)
gym.register("probe/Hog-v0", entry_point=Hog)
gym.register("probe/Sleeper-v0", entry_point=Sleeper)
