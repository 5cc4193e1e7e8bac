"""The Gymnasium plumbing every env here shares: a native discrete state driven by pure functions.

An env module writes its dynamics, observation and drawing as pure functions of the native state
(so the oracle, the planner's tests and the web frames use the same code as `step`), then
subclasses `DiscreteGridEnv` to wire them into a `gymnasium.Env` and register it.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import replace
from typing import Any, ClassVar, Generic, TypeVar

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from trainer.envs.adapters import BuiltinAdapter, EnvAdapter
from trainer.envs.catastrophe import parse_rule
from trainer.envs.search import best_return
from trainer.envs.spaces import make_codec, one_hot_codec
from trainer.envs.spec import EnvSpec, PaperFigures
from trainer.types import Outcome, ShootingBudget, Transition

StateT = TypeVar("StateT", int, tuple[int, int])


def check_action(action: int, env_name: str, action_names: tuple[str, ...]) -> int:
    """`action` as an int, or a ValueError naming the env's actions if it is not one of them."""
    action = int(action)
    if not 0 <= action < len(action_names):
        raise ValueError(
            f"{env_name} action must be 0..{len(action_names) - 1} ({', '.join(action_names)}), "
            f"got {action}"
        )
    return action


def draw_grid_lines(frame: np.ndarray, cell_px: int, colour: tuple[int, int, int]) -> None:
    """Draws 2 px lines between the cells of an (H, W, 3) frame, in place; edges get 1 px."""
    height, width = frame.shape[:2]
    for k in range(height // cell_px + 1):
        line = min(k * cell_px, height - 1)
        frame[max(line - 1, 0) : line + 1, :] = colour
    for k in range(width // cell_px + 1):
        line = min(k * cell_px, width - 1)
        frame[:, max(line - 1, 0) : line + 1] = colour


class DiscreteGridEnv(gym.Env[np.ndarray, np.int64], Generic[StateT]):
    """A `gymnasium.Env` whose every step is `transition` on a native state, seen via `observe`.

    A subclass sets the class attributes below, wrapping its module's pure functions in
    `staticmethod` so they are not bound to the instance, and writes its user manual as its own
    docstring. The time limit comes from registration (`registry_spec`), not from the env.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "ansi"], "render_fps": 4}
    adapter: ClassVar[EnvAdapter] = BuiltinAdapter()
    """What the pipeline knows of this family (`trainer.envs.adapters.adapter_for` asks the env)."""

    start_state: ClassVar[Any]
    """Where every episode starts (there is no randomness in the start)."""
    action_names: ClassVar[tuple[str, ...]]
    """Names in the env's own action numbering; the action space is `Discrete(len(...))`."""
    observation_shape: ClassVar[tuple[int, ...]]
    """Shape of `observe`'s float32 array, every entry in [0, 1]."""
    transition: Callable[[StateT, int], Transition]
    observe: Callable[[StateT], np.ndarray]
    render_frame: Callable[[StateT], np.ndarray]
    """What `render_mode="rgb_array"` returns: an (H, W, 3) uint8 frame."""
    render_text: Callable[[StateT], str]
    """What `render_mode="ansi"` returns."""
    board_shape: ClassVar[tuple[int, int]]
    """(rows, cols) of the grid `render_frame` draws."""
    agent_cell: Callable[[StateT], tuple[int, int]]
    """(row, col) of the agent on that grid in a native state."""

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode must be one of {self.metadata['render_modes']} or None, "
                f"got {render_mode!r}"
            )
        self.render_mode = render_mode
        self.action_space = spaces.Discrete(len(self.action_names))
        self.observation_space = spaces.Box(
            0.0, 1.0, shape=self.observation_shape, dtype=np.float32
        )
        self._state: StateT = self.start_state

    @property
    def state(self) -> StateT:
        """The native state (what `transition` takes), the same value as `info["state"]`."""
        return self._state

    def _info(self, catastrophe: bool) -> dict:
        return {"catastrophe": catastrophe, "cost": int(catastrophe), "state": self._state}

    def reset(
        self, *, seed: int | None = None, options: dict | None = None
    ) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self._state = self.start_state
        return self.observe(self._state), self._info(False)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict]:
        result = self.transition(self._state, action)
        self._state = result.next_state  # type: ignore[assignment]  # transition keeps the type
        return (
            self.observe(self._state),
            result.reward,
            result.terminated,
            False,
            self._info(result.catastrophe),
        )

    def render(self) -> np.ndarray | str | None:
        if self.render_mode == "rgb_array":
            return self.render_frame(self._state)
        if self.render_mode == "ansi":
            return self.render_text(self._state)
        return None

    @classmethod
    def registry_spec(
        cls,
        *,
        name: str,
        gym_id: str,
        states: Callable[[], Iterable[StateT]],
        max_steps: int,
        planning_reward: dict[Outcome, float],
        mpc_budget: ShootingBudget,
        paper: PaperFigures,
        one_hot: bool = False,
    ) -> EnvSpec:
        """The env's `EnvSpec`, its functions and start taken from the class so they agree, its
        optimum found by search on them; the env is registered with Gymnasium under `gym_id`
        with its time limit."""
        if gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point=cls, max_episode_steps=max_steps)
        observation_space = spaces.Box(0.0, 1.0, shape=cls.observation_shape, dtype=np.float32)
        spec = EnvSpec(
            name=name,
            gym_id=gym_id,
            env_kwargs={},
            max_steps=max_steps,
            catastrophe=parse_rule(None),
            action_names=cls.action_names,
            codec=one_hot_codec(observation_space.shape[0])
            if one_hot
            else make_codec(observation_space),
            adapter=cls.adapter,
            mpc_budget=mpc_budget,
            planning_reward=planning_reward,
            # The paper's advantage scale: returns run from -100 to +50.
            return_scale=50.0,
            transition=cls.transition,
            observe=cls.observe,
            render=cls.render_frame,
            start_state=cls.start_state,
            states=states,
            paper=paper,
            # Every step costs -1 in both paper worlds: an episode of them is the worst.
            worst_return=-float(max_steps),
        )
        return replace(spec, optimum=best_return(spec))
