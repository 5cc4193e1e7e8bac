"""The reward axis follows each env's spec: its optimum on top, its worst return at the bottom."""

from __future__ import annotations

from app.live.page import reward_range
from trainer.envs import resolve_env


def test_reward_axis_of_the_paper_worlds_runs_from_worst_to_best() -> None:
    assert reward_range([resolve_env("gridworld")], [-30.0, 10.0]) == (-100.0, 45.0)
    assert reward_range([resolve_env("gridworld"), resolve_env("island")], [0.0]) == (-100.0, 47.0)


def test_reward_axis_of_a_zero_one_env_is_not_squashed() -> None:
    lake = resolve_env("FrozenLake8x8-v1", {"is_slippery": False}, "terminated-without-reward")
    lava = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
    assert reward_range([lake], [0.0, 0.5]) == (0.0, 1.0)
    assert reward_range([lava], [0.0, 0.955]) == (0.0, 0.955)  # optimum unknown: the data's top
    assert reward_range([lava], []) is None
