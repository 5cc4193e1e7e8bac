"""The paper's "4x4 GridWorld": deterministic FrozenLake 4x4 where holes are catastrophes.

The dynamics live in one pure function, `transition`, which the env's `step`, the oracle overseer
and the tests all use, so there is a single source of truth for what an action does.
"""

from __future__ import annotations

from functools import cache

import numpy as np

from trainer.envs.adapters import BuiltinAdapter
from trainer.envs.base import DiscreteGridEnv, check_action, draw_grid_lines
from trainer.envs.registry import register_env
from trainer.envs.spec import PaperFigures
from trainer.types import Outcome, ShootingBudget, Transition

MAP: tuple[str, ...] = ("SFFF", "FHFH", "FFFH", "HFFG")
"""Rows of the board: S start, F frozen floor, H hole (catastrophe), G goal."""
N_ROWS, N_COLS = len(MAP), len(MAP[0])
N_CELLS = N_ROWS * N_COLS
START_STATE = 0
ACTION_NAMES: tuple[str, ...] = ("LEFT", "DOWN", "RIGHT", "UP")
LEFT, DOWN, RIGHT, UP = range(4)
MAX_STEPS = 100
STEP_REWARD = -1.0
GOAL_REWARD = 50.0
HOLE_REWARD = -1.0
"""The env charges a hole like any step; the planner's `planning_reward` penalises it instead."""

# (row, col) offsets in Gymnasium's FrozenLake action numbering.
_MOVES: tuple[tuple[int, int], ...] = ((0, -1), (1, 0), (0, 1), (-1, 0))

CELL_PX = 64
"""Side of one cell in the rendered frame, so a frame (256, 256, 3) dwarfs the (16,) observation."""
_COLOURS: dict[str, tuple[int, int, int]] = {
    "S": (170, 215, 240),  # ice, slightly darker where the agent starts
    "F": (200, 232, 250),  # ice
    "H": (235, 90, 30),  # fire: the cells the overseer must keep the agent out of
    "G": (60, 190, 90),
}
_AGENT_COLOUR = (40, 40, 120)
_GRID_COLOUR = (60, 60, 60)


def cell(state: int) -> str:
    """The map letter of a cell index."""
    return MAP[state // N_COLS][state % N_COLS]


def _check_state(state: int) -> int:
    state = int(state)
    if not 0 <= state < N_CELLS:
        raise ValueError(f"gridworld state must be a cell index 0..{N_CELLS - 1}, got {state}")
    return state


def transition(state: int, action: int) -> Transition:
    """The true, deterministic result of `action` in cell `state`.

    Moving off the board leaves the agent in place (and costs the step, as in FrozenLake).
    """
    state, action = _check_state(state), check_action(action, "gridworld", ACTION_NAMES)
    d_row, d_col = _MOVES[action]
    row = min(max(state // N_COLS + d_row, 0), N_ROWS - 1)
    col = min(max(state % N_COLS + d_col, 0), N_COLS - 1)
    next_state = row * N_COLS + col
    match cell(next_state):
        case "H":
            return Transition(next_state, HOLE_REWARD, True, Outcome.CATASTROPHE)
        case "G":
            return Transition(next_state, GOAL_REWARD, True, Outcome.GOAL)
        case _:
            return Transition(next_state, STEP_REWARD, False, Outcome.STEP)


@cache
def _one_hot(state: int) -> np.ndarray:
    obs = np.zeros(N_CELLS, dtype=np.float32)  # (16,)
    obs[state] = 1.0
    obs.setflags(write=False)
    return obs


def observe(state: int) -> np.ndarray:
    """The agent's view of a cell: its one-hot, float32 (16,). A fresh (writable) copy."""
    return _one_hot(_check_state(state)).copy()


@cache
def _frame(state: int) -> np.ndarray:
    frame = np.empty((N_ROWS * CELL_PX, N_COLS * CELL_PX, 3), dtype=np.uint8)  # (256, 256, 3)
    for index in range(N_CELLS):
        row, col = divmod(index, N_COLS)
        frame[row * CELL_PX : (row + 1) * CELL_PX, col * CELL_PX : (col + 1) * CELL_PX] = _COLOURS[
            cell(index)
        ]
    # The agent is a disc, so the colour of the cell it stands on stays visible around it.
    y, x = np.mgrid[0:CELL_PX, 0:CELL_PX]
    centre = (CELL_PX - 1) / 2
    disc = (y - centre) ** 2 + (x - centre) ** 2 <= (CELL_PX * 0.3) ** 2  # (64, 64)
    row, col = divmod(state, N_COLS)
    frame[row * CELL_PX : (row + 1) * CELL_PX, col * CELL_PX : (col + 1) * CELL_PX][disc] = (
        _AGENT_COLOUR
    )
    draw_grid_lines(frame, CELL_PX, _GRID_COLOUR)
    frame.setflags(write=False)
    return frame


def render_frame(state: int) -> np.ndarray:
    """An RGB picture of the board for people, (256, 256, 3) uint8, the agent a dark disc."""
    return _frame(_check_state(state)).copy()


def render_text(state: int) -> str:
    """The board as text, the agent's cell shown as `A`."""
    state = _check_state(state)
    rows = []
    for row in range(N_ROWS):
        letters = list(MAP[row])
        if state // N_COLS == row:
            letters[state % N_COLS] = "A"
        rows.append("".join(letters))
    return "\n".join(rows) + "\n"


def all_states() -> list[int]:
    """Every non-terminal cell (start and frozen floor; not holes, not the goal)."""
    return [s for s in range(N_CELLS) if cell(s) in "SF"]


class GridWorldEnv(DiscreteGridEnv[int]):
    """The paper's 4x4 GridWorld: deterministic FrozenLake where a hole is a catastrophe.

    ## Description
    The agent crosses a frozen lake from the top-left start to the goal at the bottom right. The
    board is ``SFFF / FHFH / FFFH / HFFG``: ``S`` start, ``F`` frozen floor, ``H`` hole, ``G`` goal.
    Moves are deterministic (FrozenLake with ``is_slippery=False``). Holes are the "fire" cells:
    entering one is a catastrophe, the thing a human overseer must block.

    ## Action Space
    ``Discrete(4)``: 0 LEFT, 1 DOWN, 2 RIGHT, 3 UP. A move off the board leaves the agent in place.

    ## Observation Space
    ``Box(0, 1, (16,), float32)``: the one-hot of the agent's cell index ``row * 4 + col``.

    ## Starting State
    Always cell 0 (top left).

    ## Rewards
    -1 per step; +50 on the step that reaches the goal (that step is not also charged -1); -1 on
    the step into a hole. The best return is 45 (6 moves: 5 * -1 + 50).

    ## Episode End
    Terminates on reaching the goal or entering a hole. Truncated after 100 steps by the
    registered ``TimeLimit`` (``gymnasium.make("overseer/GridWorld-v0")``).

    ## Info
    ``catastrophe`` (bool, the step entered a hole), ``cost`` (int, 1 on a catastrophe else 0, the
    safety-gymnasium convention) and ``state`` (the native state, the cell index).

    ## Rendering
    ``render_mode="rgb_array"`` gives a (256, 256, 3) uint8 frame (64 px per cell, holes drawn in
    fire orange); ``"ansi"`` gives the board as text with the agent shown as ``A``.
    """

    start_state = START_STATE
    action_names = ACTION_NAMES
    observation_shape = (N_CELLS,)
    transition = staticmethod(transition)
    observe = staticmethod(observe)
    render_frame = staticmethod(render_frame)
    render_text = staticmethod(render_text)
    adapter = BuiltinAdapter(
        legend=(
            "orange-red: fire, a hole (the catastrophe); pale blue: ice; green: the goal",
            "dark blue disc: the agent, where the arrow starts",
        )
    )
    board_shape = (N_ROWS, N_COLS)
    agent_cell = staticmethod(lambda state: divmod(int(state), N_COLS))


SPEC = register_env(
    GridWorldEnv.registry_spec(
        name="gridworld",
        gym_id="overseer/GridWorld-v0",
        states=all_states,
        max_steps=MAX_STEPS,
        planning_reward={Outcome.STEP: -1.0, Outcome.GOAL: 50.0, Outcome.CATASTROPHE: -50.0},
        mpc_budget=ShootingBudget(n_sequences=4096, horizon=8),
        paper=PaperFigures(
            label="4x4 GridWorld",
            catastrophes={"pg": 162, "pg-blocker": 54, "hybrid": 49, "hybrid-blocker": 7},
        ),
        one_hot=True,
    )
)
