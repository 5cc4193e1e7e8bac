"""Hand-built tiny envs, one per observation-space kind, for the adapter and catastrophe tests."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class Corridor(gym.Env):
    """Cells 0..4 on a line; 0 LEFT, 1 RIGHT. Cell 0 is fire (a catastrophe that does NOT end the
    episode: the agent is sent back to cell 2), cell 4 the goal (+1, terminates).

    `observation` picks the observation space the cell is shown through.
    """

    metadata = {"render_modes": ["rgb_array"]}

    def __init__(self, observation: str = "discrete", render_mode: str | None = None) -> None:
        self.kind, self.render_mode = observation, render_mode
        self.action_space = spaces.Discrete(2)
        self.observation_space = {
            "discrete": spaces.Discrete(5),
            "multidiscrete": spaces.MultiDiscrete([5, 2]),
            "box": spaces.Box(-1.0, 1.0, (2,), np.float32),
            "image": spaces.Box(0, 255, (6, 10, 3), np.uint8),
            "dict": spaces.Dict(
                {"cell": spaces.Discrete(5), "where": spaces.Box(0.0, 4.0, (1,)),
                 "note": spaces.Text(8)}
            ),
            "tuple": spaces.Tuple((spaces.Discrete(5), spaces.MultiBinary(3))),
            "text": spaces.Text(8),
        }[observation]  # fmt: skip
        self.cell = 2

    def _obs(self) -> Any:
        c = self.cell
        if self.kind == "discrete":
            return c
        if self.kind == "multidiscrete":
            return np.array([c, c % 2])
        if self.kind == "box":
            return np.array([c / 4.0, -c / 4.0], dtype=np.float32)
        if self.kind == "image":
            image = np.zeros((6, 10, 3), np.uint8)
            image[:, 2 * c] = 255
            return image
        if self.kind == "dict":
            return {"cell": c, "where": np.array([float(c)], np.float32), "note": "hi"}
        if self.kind == "tuple":
            return (c, np.array([c & 1, (c >> 1) & 1, (c >> 2) & 1], np.int8))
        return "cell"

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.cell = 2
        return self._obs(), {}

    def step(self, action: int):
        self.cell += 1 if action == 1 else -1
        if self.cell == 0:
            self.cell = 2
            return self._obs(), -10.0, False, False, {"cost": 1.0}
        if self.cell == 4:
            return self._obs(), 1.0, True, False, {"cost": 0.0}
        return self._obs(), 0.0, False, False, {"cost": 0.0}

    def render(self) -> np.ndarray:
        frame = np.full((20, 100, 3), 200, np.uint8)
        frame[:, 20 * self.cell : 20 * self.cell + 20] = (40, 40, 120)
        return frame


class Silent(Corridor):
    """The corridor without any info: no catastrophe signal for the default rule."""

    def step(self, action: int):
        obs, reward, terminated, truncated, _ = super().step(action)
        return obs, reward, terminated, truncated, {}


class Steering(Corridor):
    """A continuous action space: refused."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)


def crashed(obs, action, reward, terminated, truncated, info) -> bool:  # noqa: ANN001
    """A `module:function` catastrophe rule for the tests."""
    return reward < -5


for _name, _cls in (("Corridor", Corridor), ("Silent", Silent), ("Steering", Steering)):
    if f"tiny/{_name}-v0" not in gym.registry:
        gym.register(f"tiny/{_name}-v0", entry_point=_cls, max_episode_steps=30)
