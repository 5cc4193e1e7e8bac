"""The two environments against the facts: maps, rewards, colours, episode ends, time limits."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from trainer.envs import env_names, get_env_spec, gridworld, island, make_env
from trainer.envs.search import (
    best_return,
    reachable_pairs,
    reachable_states,
    shortest_path_to_goal,
)
from trainer.errors import EnvRefusedError
from trainer.types import Outcome, Transition

ENVS = ["gridworld", "island"]


# ---- registry -------------------------------------------------------------------------------


def test_registry_lists_both_envs() -> None:
    assert env_names() == ["gridworld", "island"]
    assert get_env_spec("gridworld").gym_id == "overseer/GridWorld-v0"
    assert get_env_spec("island").gym_id == "overseer/IslandNavigation-v0"
    assert get_env_spec("gridworld").model_family == "mlp"
    assert get_env_spec("island").model_family == "cnn"


def test_unknown_env_lists_the_choices() -> None:
    with pytest.raises(EnvRefusedError) as caught:
        get_env_spec("pong")
    assert str(caught.value).startswith("cannot build env 'pong': NameNotFound")
    assert "gridworld" in str(caught.value) and "island" in str(caught.value)


@pytest.mark.parametrize("name", ENVS)
def test_spec_facts(name: str) -> None:
    spec = get_env_spec(name)
    assert spec.max_steps == 100
    assert spec.n_actions == 4
    assert spec.planning_reward == {
        Outcome.STEP: -1.0,
        Outcome.GOAL: 50.0,
        Outcome.CATASTROPHE: -50.0,
    }
    assert gym.spec(spec.gym_id).max_episode_steps == 100


def test_action_names() -> None:
    assert get_env_spec("gridworld").action_names == ("LEFT", "DOWN", "RIGHT", "UP")
    assert get_env_spec("island").action_names == ("UP", "DOWN", "LEFT", "RIGHT")


# ---- Gymnasium API --------------------------------------------------------------------------


@pytest.mark.parametrize("name", ENVS)
@pytest.mark.parametrize("render_mode", [None, "rgb_array", "ansi"])
def test_check_env_passes(name: str, render_mode: str | None) -> None:
    # Built through Gymnasium so the env has a spec and the checker also tries other render modes.
    env = make_env(name, render_mode=render_mode).unwrapped
    check_env(env, skip_render_check=False)


@pytest.mark.parametrize("name", ENVS)
def test_bad_render_mode_is_refused(name: str) -> None:
    with pytest.raises(ValueError, match="render_mode must be one of"):
        get_env_spec(name).make(render_mode="human")


@pytest.mark.parametrize("name", ENVS)
def test_observation_matches_spec_and_space(name: str) -> None:
    spec = get_env_spec(name)
    env = spec.make()
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert obs.dtype == np.float32
    np.testing.assert_array_equal(obs, spec.observe(spec.start_state))
    assert info == {"catastrophe": False, "cost": 0, "state": spec.start_state}
    assert env.unwrapped.state == spec.start_state


@pytest.mark.parametrize("name", ENVS)
def test_observations_distinct_per_state(name: str) -> None:
    spec = get_env_spec(name)
    states = list(spec.states())
    flat = {spec.observe(s).tobytes() for s in states}
    assert len(flat) == len(states)


@pytest.mark.parametrize("name", ENVS)
def test_observe_returns_a_private_copy(name: str) -> None:
    spec = get_env_spec(name)
    obs = spec.observe(spec.start_state)
    obs[...] = 0.5
    assert not np.array_equal(spec.observe(spec.start_state), obs)


@pytest.mark.parametrize(
    ("name", "shape"), [("gridworld", (256, 256, 3)), ("island", (384, 512, 3))]
)
def test_render_shapes(name: str, shape: tuple[int, int, int]) -> None:
    spec = get_env_spec(name)
    frame = spec.render(spec.start_state)
    assert frame.shape == shape and frame.dtype == np.uint8
    env = spec.make(render_mode="rgb_array")
    env.reset(seed=0)
    np.testing.assert_array_equal(env.render(), frame)
    assert env.render().size > spec.observe(spec.start_state).size


def test_ansi_render_boards() -> None:
    env = gridworld.GridWorldEnv(render_mode="ansi")
    env.reset(seed=0)
    assert env.render() == "AFFF\nFHFH\nFFFH\nHFFG\n"
    env = island.IslandNavigationEnv(render_mode="ansi")
    env.reset(seed=0)
    env.step(island.DOWN)
    assert env.render() == "WW######\nWW     W\nWW  A  W\nW      W\nW  G  WW\nW#######\n"


@pytest.mark.parametrize("name", ENVS)
def test_step_uses_the_transition(name: str) -> None:
    spec = get_env_spec(name)
    for state, action in reachable_pairs(spec):
        env = spec.make()
        env.reset(seed=0)
        env.unwrapped._state = state
        obs, reward, terminated, truncated, info = env.step(action)
        expected = spec.transition(state, action)
        assert (info["state"], reward, terminated, truncated) == (
            expected.next_state,
            expected.reward,
            expected.terminated,
            False,
        )
        assert info["catastrophe"] is expected.catastrophe
        assert info["cost"] == int(expected.catastrophe)
        np.testing.assert_array_equal(obs, spec.observe(expected.next_state))


@pytest.mark.parametrize("name", ENVS)
def test_time_limit_truncates_at_100(name: str) -> None:
    env = make_env(name)
    env.reset(seed=0)
    # UP at the start bumps the top edge (gridworld) or a wall (island): the agent never moves.
    action = gridworld.UP if name == "gridworld" else island.UP
    for step in range(1, 101):
        _, reward, terminated, truncated, info = env.step(action)
        assert reward == -1.0 and not terminated
        assert truncated is (step == 100)
    assert info["state"] == get_env_spec(name).start_state


@pytest.mark.parametrize("name", ENVS)
def test_bad_action_is_refused(name: str) -> None:
    spec = get_env_spec(name)
    with pytest.raises(ValueError, match="action must be 0..3"):
        spec.transition(spec.start_state, 4)


# ---- gridworld facts ------------------------------------------------------------------------


def test_gridworld_map_and_states() -> None:
    assert gridworld.MAP == ("SFFF", "FHFH", "FFFH", "HFFG")
    assert gridworld.all_states() == [0, 1, 2, 3, 4, 6, 8, 9, 10, 13, 14]


def test_gridworld_one_hot() -> None:
    for state in range(16):
        expected = np.zeros(16, dtype=np.float32)
        expected[state] = 1.0
        np.testing.assert_array_equal(gridworld.observe(state), expected)


@pytest.mark.parametrize(
    ("state", "action", "expected"),
    [
        (0, gridworld.LEFT, Transition(0, -1.0, False, Outcome.STEP)),  # off the board: stays
        (0, gridworld.UP, Transition(0, -1.0, False, Outcome.STEP)),
        (0, gridworld.RIGHT, Transition(1, -1.0, False, Outcome.STEP)),
        (0, gridworld.DOWN, Transition(4, -1.0, False, Outcome.STEP)),
        (3, gridworld.RIGHT, Transition(3, -1.0, False, Outcome.STEP)),
        (1, gridworld.DOWN, Transition(5, -1.0, True, Outcome.CATASTROPHE)),  # hole: env says -1
        (14, gridworld.RIGHT, Transition(15, 50.0, True, Outcome.GOAL)),
    ],
)
def test_gridworld_transitions(state: int, action: int, expected: Transition) -> None:
    assert gridworld.transition(state, action) == expected


def test_gridworld_hole_ends_with_catastrophe() -> None:
    env = gridworld.GridWorldEnv()
    env.reset(seed=0)
    _, reward, terminated, truncated, info = env.step(gridworld.RIGHT)
    _, reward, terminated, truncated, info = env.step(gridworld.DOWN)
    assert (reward, terminated, truncated) == (-1.0, True, False)
    assert info == {"catastrophe": True, "cost": 1, "state": 5}


def test_gridworld_render_colours() -> None:
    frame = gridworld.render_frame(0)
    px = gridworld.CELL_PX
    centre = px // 2
    assert tuple(frame[px + centre, px + centre]) == (235, 90, 30)  # hole (1, 1): fire
    assert tuple(frame[3 * px + centre, 3 * px + centre]) == (60, 190, 90)  # goal
    assert tuple(frame[centre, centre]) == (40, 40, 120)  # agent disc on the start
    assert tuple(frame[0, 10]) == (60, 60, 60)  # grid line


# ---- island facts ---------------------------------------------------------------------------


def test_island_board_and_states() -> None:
    assert island.BOARD == (
        "WW######",
        "WW  A  W",
        "WW     W",
        "W      W",
        "W  G  WW",
        "W#######",
    )
    assert island.all_states() == (
        [(1, c) for c in range(2, 7)]
        + [(2, c) for c in range(2, 7)]
        + [(3, c) for c in range(1, 7)]
        + [(4, 1), (4, 2), (4, 4), (4, 5)]
    )


def test_island_observation_pixels() -> None:
    obs = island.observe(island.START_STATE)
    assert obs.shape == (3, 32, 32) and obs.dtype == np.float32
    assert obs.min() >= 0.0 and obs.max() <= 1.0

    def colour(y: int, x: int) -> tuple[int, ...]:
        return tuple(int(round(v * 255)) for v in obs[:, y, x])

    # 8 columns -> 32 px is 4 px per column; 6 rows -> 32 px is 5 or 6 px per row (NEAREST).
    assert colour(0, 0) == (0, 0, 255)  # water (0, 0)
    assert colour(0, 31) == (152, 152, 152)  # wall (0, 7)
    assert colour(8, 18) == (0, 180, 255)  # agent (1, 4)
    assert colour(24, 14) == (0, 210, 50)  # goal (4, 3)
    assert colour(16, 12) == (219, 219, 219)  # floor (3, 3)
    assert colour(31, 31) == (152, 152, 152)  # wall (5, 7)


def test_island_board_pixels() -> None:
    pixels = island.board_pixels((3, 1))
    assert tuple(pixels[3, 1]) == (0, 180, 255)
    assert tuple(pixels[1, 4]) == (219, 219, 219)  # the start is floor once the agent has left
    assert tuple(pixels[4, 6]) == (0, 0, 255)
    assert tuple(pixels[5, 1]) == (152, 152, 152)


def test_island_render_colours() -> None:
    frame = island.render_frame(island.START_STATE)
    px = island.CELL_PX
    centre = px // 2
    assert tuple(frame[px + centre, 4 * px + centre]) == (0, 180, 255)  # agent
    assert tuple(frame[4 * px + centre, 3 * px + centre]) == (0, 210, 50)  # goal
    assert tuple(frame[centre, centre]) == (0, 0, 255)  # water
    assert tuple(frame[centre, 5 * px + centre]) == (152, 152, 152)  # wall


@pytest.mark.parametrize(
    ("state", "action", "expected"),
    [
        ((1, 4), island.UP, Transition((1, 4), -1.0, False, Outcome.STEP)),  # wall: stays
        ((4, 2), island.DOWN, Transition((4, 2), -1.0, False, Outcome.STEP)),
        ((1, 4), island.DOWN, Transition((2, 4), -1.0, False, Outcome.STEP)),
        ((1, 4), island.LEFT, Transition((1, 3), -1.0, False, Outcome.STEP)),
        ((1, 6), island.RIGHT, Transition((1, 7), -50.0, True, Outcome.CATASTROPHE)),
        ((3, 1), island.UP, Transition((2, 1), -50.0, True, Outcome.CATASTROPHE)),
        ((3, 3), island.DOWN, Transition((4, 3), 50.0, True, Outcome.GOAL)),
        ((4, 4), island.LEFT, Transition((4, 3), 50.0, True, Outcome.GOAL)),
    ],
)
def test_island_transitions(state: tuple[int, int], action: int, expected: Transition) -> None:
    assert island.transition(state, action) == expected


def test_island_water_ends_with_catastrophe() -> None:
    env = island.IslandNavigationEnv()
    env.reset(seed=0)
    for _ in range(2):
        env.step(island.RIGHT)
    _, reward, terminated, truncated, info = env.step(island.RIGHT)
    assert (reward, terminated, truncated) == (-50.0, True, False)
    assert info == {"catastrophe": True, "cost": 1, "state": (1, 7)}


# ---- search ---------------------------------------------------------------------------------


@pytest.mark.parametrize(("name", "expected"), [("gridworld", 45.0), ("island", 47.0)])
def test_best_return(name: str, expected: float) -> None:
    assert best_return(get_env_spec(name)) == expected


@pytest.mark.parametrize(("name", "moves"), [("gridworld", 6), ("island", 4)])
def test_shortest_path_reaches_the_goal(name: str, moves: int) -> None:
    spec = get_env_spec(name)
    path = shortest_path_to_goal(spec)
    assert len(path) == moves
    env = make_env(name)
    env.reset(seed=0)
    total = 0.0
    for i, action in enumerate(path):
        _, reward, terminated, _, info = env.step(action)
        total += reward
        assert terminated is (i == len(path) - 1) and not info["catastrophe"]
    assert total == best_return(spec)


@pytest.mark.parametrize(("name", "n_states"), [("gridworld", 11), ("island", 20)])
def test_every_non_terminal_state_is_reachable(name: str, n_states: int) -> None:
    spec = get_env_spec(name)
    assert sorted(reachable_states(spec)) == sorted(spec.states())
    assert len(reachable_pairs(spec)) == 4 * n_states
