"""Env adapters: what the pipeline and the web page need to know of a family of envs.

An adapter is picked by the class of the env it wraps (never by the env's id or a class name): an
env that declares its own `adapter` (the paper's worlds), Gymnasium's toy-text grids (FrozenLake,
CliffWalking) and Taxi, Minigrid, and a generic fallback. It says
what the env's state is as JSON (for the API), what its actions are called, where the agent stands
on the rendered board and which way an action moves it (the page's arrow), whether the env is
deterministic, and, where one exists, its exact transition table.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.toy_text import CliffWalkingEnv, FrozenLakeEnv, TaxiEnv

from trainer.envs.spaces import ObservationCodec, Segment, vector_codec

Move = tuple[int, int]
"""(d_row, d_col) of a move on the board."""

COMPASS: dict[str, Move] = {"left": (0, -1), "right": (0, 1), "up": (-1, 0), "down": (1, 0)}
"""Action names that are moves on a grid (compared in lower case)."""

TransitionTable = dict[int, dict[int, list[tuple[float, int, float, bool]]]]
"""Gymnasium toy-text's `P[s][a]`: a list of (probability, next state, reward, terminated)."""


class EnvAdapter:
    """The generic adapter: no state, numbered actions, no board, stochasticity unknown."""

    deterministic: bool | None = None
    """True when every step is a function of the state (an oracle needs one copy of the env),
    False when it is not, None when unknown (the oracle samples several reseeded copies)."""

    def state(self, env: gym.Env) -> Any:
        """The env's situation as a JSON value for the API; None where it has none to show."""
        return None

    def action_names(self, env: gym.Env) -> tuple[str, ...]:
        n = int(env.action_space.n)
        meanings = getattr(env.unwrapped, "get_action_meanings", None)
        if callable(meanings):
            names = tuple(str(m) for m in meanings())
            if len(names) == n:
                return names
        return tuple(f"action {a}" for a in range(n))

    def codec(self, space: gym.Space) -> ObservationCodec | None:
        """A family-specific observation codec; None takes `make_codec`'s."""
        return None

    def board(self, env: gym.Env) -> tuple[int, int] | None:
        """(rows, cols) of the grid the rendered frame shows; None if it is not a grid."""
        return None

    def agent_cell(self, env: gym.Env) -> tuple[int, int] | None:
        """(row, col) of the agent on the board."""
        return None

    def move(self, env: gym.Env, action: int, name: str) -> Move | None:
        """Which way `action` moves the agent on the board; None if it is not a move."""
        return COMPASS.get(name.lower())

    def board_area(self, env: gym.Env) -> tuple[float, float, float, float] | None:
        """(left, top, right, bottom) pixels of the board's cells on the env's `rgb_array`
        frame, where they fill only part of it; None when the board is the whole frame."""
        return None

    def spot(self, env: gym.Env, action: int, name: str) -> str | None:
        """For an action done where the agent stands (Taxi's pickup): a letter to draw on it."""
        return None

    def turn(self, env: gym.Env, action: int, name: str) -> tuple[Move, int] | None:
        """For an action that turns the agent on the spot: the way it faces now, and -1 for a
        counter-clockwise quarter turn on screen, +1 for a clockwise one; None otherwise."""
        return None

    def hazards(self, env: gym.Env) -> list[tuple[int, int]]:
        """(row, col) of the board's cells a person must keep the agent out of, where the env's
        own picture does not make them plain (marked on frames)."""
        return []

    def legend(self) -> tuple[str, ...]:
        """What the family's frames show, a line per thing (the run page's legend)."""
        return ()

    def transition_table(self, env: gym.Env) -> TransitionTable | None:
        return None


class BuiltinAdapter(EnvAdapter):
    """The paper's worlds (`DiscreteGridEnv`): a native state, its pure transition function."""

    deterministic = True

    def __init__(self, legend: tuple[str, ...] = ()) -> None:
        self._legend = legend

    def legend(self) -> tuple[str, ...]:
        return self._legend

    def state(self, env: gym.Env) -> Any:
        state = env.unwrapped.state
        return int(state) if isinstance(state, int | np.integer) else [int(v) for v in state]

    def action_names(self, env: gym.Env) -> tuple[str, ...]:
        return tuple(env.unwrapped.action_names)

    def board(self, env: gym.Env) -> tuple[int, int] | None:
        return env.unwrapped.board_shape

    def agent_cell(self, env: gym.Env) -> tuple[int, int] | None:
        return env.unwrapped.agent_cell(env.unwrapped.state)


class TableAdapter(EnvAdapter):
    """Gymnasium's toy-text envs: state `s` an integer, the exact transition table `P` on the env
    (deterministic where every move has one outcome)."""

    def __init__(self, env: gym.Env) -> None:
        table = self.transition_table(env)
        self.deterministic = table is not None and all(
            len(outcomes) == 1 for by_action in table.values() for outcomes in by_action.values()
        )

    def state(self, env: gym.Env) -> Any:
        return int(env.unwrapped.s)

    def transition_table(self, env: gym.Env) -> TransitionTable | None:
        return getattr(env.unwrapped, "P", None)


class ToyTextGridAdapter(TableAdapter):
    """Gymnasium's FrozenLake and CliffWalking: state `s` is the cell `row * ncol + col`."""

    NAMES: dict[type[gym.Env], tuple[str, ...]] = {
        FrozenLakeEnv: ("LEFT", "DOWN", "RIGHT", "UP"),
        CliffWalkingEnv: ("UP", "RIGHT", "DOWN", "LEFT"),
    }

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.frozen_lake = isinstance(env.unwrapped, FrozenLakeEnv)

    def action_names(self, env: gym.Env) -> tuple[str, ...]:
        return next(names for cls, names in self.NAMES.items() if isinstance(env.unwrapped, cls))

    def board(self, env: gym.Env) -> tuple[int, int] | None:
        unwrapped = env.unwrapped
        if hasattr(unwrapped, "nrow"):
            return int(unwrapped.nrow), int(unwrapped.ncol)
        return tuple(int(v) for v in unwrapped.shape)  # type: ignore[return-value]

    def agent_cell(self, env: gym.Env) -> tuple[int, int] | None:
        board = self.board(env)
        assert board is not None
        return divmod(int(env.unwrapped.s), board[1])

    def hazards(self, env: gym.Env) -> list[tuple[int, int]]:
        if not self.frozen_lake:
            return []  # CliffWalking draws its cliff plainly
        desc = env.unwrapped.desc
        return [(int(r), int(c)) for r, c in zip(*np.nonzero(desc == b"H"), strict=True)]

    def legend(self) -> tuple[str, ...]:
        if self.frozen_lake:
            return (
                "dark cell ringed in white: a hole (the catastrophe); pale blue: ice",
                "the agent: where the arrow starts; G: the goal",
            )
        return (
            "brown cells along the bottom: the cliff (the catastrophe)",
            "the agent, where the arrow starts; the flag: the goal",
        )


class TaxiAdapter(TableAdapter):
    """Gymnasium's Taxi: state `s` encodes (taxi row, taxi col, passenger, destination) on a
    5 x 5 grid drawn inside a frame, below a house (the grid fills only part of the picture)."""

    NAMES = ("SOUTH", "NORTH", "EAST", "WEST", "PICKUP", "DROPOFF")
    _MOVES: dict[str, Move] = {"SOUTH": (1, 0), "NORTH": (-1, 0), "EAST": (0, 1), "WEST": (0, -1)}
    _SPOTS = {"PICKUP": "P", "DROPOFF": "D"}
    SIZE = 5

    def action_names(self, env: gym.Env) -> tuple[str, ...]:
        return self.NAMES

    def board(self, env: gym.Env) -> tuple[int, int] | None:
        return self.SIZE, self.SIZE

    def board_area(self, env: gym.Env) -> tuple[float, float, float, float] | None:
        # Where the env draws the taxi in cell (0, 0) and in (1, 1): the grid's origin and step.
        (x0, y0), (x1, y1) = (env.unwrapped.get_surf_loc(loc) for loc in ((0, 0), (1, 1)))
        return x0, y0, x0 + self.SIZE * (x1 - x0), y0 + self.SIZE * (y1 - y0)

    def agent_cell(self, env: gym.Env) -> tuple[int, int] | None:
        row, col, _, _ = env.unwrapped.decode(env.unwrapped.s)
        return int(row), int(col)

    def move(self, env: gym.Env, action: int, name: str) -> Move | None:
        return self._MOVES.get(name)

    def spot(self, env: gym.Env, action: int, name: str) -> str | None:
        return self._SPOTS.get(name)

    def legend(self) -> tuple[str, ...]:
        return (
            "the taxi: where the arrow starts (green once the passenger is aboard); "
            "dark lines: walls it cannot cross",
            "R, G, Y, B: the four stands; the figure: the passenger waiting; the dark frame: "
            "where the passenger wants to go",
            "badge P: pick the passenger up here; badge D: drop them off here (either where it "
            "is not allowed costs -10)",
        )


class MinigridAdapter(EnvAdapter):
    """Minigrid: state `[x, y, direction]`; the egocentric view one-hot per cell.

    The view's three channels are categories (object type, colour, door state), not intensities,
    so each cell becomes three one-hot segments: the dynamics model then predicts categories and a
    rollout stays on valid views. Minigrid is deterministic given its layout.
    """

    deterministic = True
    _FORWARD_BY_DIR: tuple[Move, ...] = ((0, 1), (1, 0), (0, -1), (-1, 0))
    """`agent_dir` 0 right, 1 down, 2 left, 3 up, as (d_row, d_col)."""

    def state(self, env: gym.Env) -> Any:
        unwrapped = env.unwrapped
        x, y = unwrapped.agent_pos
        return [int(x), int(y), int(unwrapped.agent_dir)]

    def action_names(self, env: gym.Env) -> tuple[str, ...]:
        return tuple(a.name for a in env.unwrapped.actions)

    def codec(self, space: gym.Space) -> ObservationCodec | None:
        from minigrid.core.constants import COLOR_TO_IDX, OBJECT_TO_IDX, STATE_TO_IDX

        if not isinstance(space, gym.spaces.Dict) or "image" not in space.spaces:
            return None
        view = space["image"].shape
        sizes = (len(OBJECT_TO_IDX), len(COLOR_TO_IDX), len(STATE_TO_IDX))
        offsets = np.cumsum([0, *sizes])[:-1]  # (3,)
        n_cells = view[0] * view[1]
        width = sum(sizes)
        cell_base = (np.arange(n_cells) * width)[:, None]  # (cells, 1)

        def encode_view(obs: Any) -> np.ndarray:
            image = np.asarray(obs["image"], dtype=np.int64).reshape(n_cells, 3)
            out = np.zeros(n_cells * width, dtype=np.float32)
            out[(cell_base + offsets + image).reshape(-1)] = 1.0
            return out

        def encode_direction(obs: Any) -> np.ndarray:
            out = np.zeros(4, dtype=np.float32)
            out[int(obs["direction"])] = 1.0
            return out

        view_segments = [Segment("onehot", n) for _ in range(n_cells) for n in sizes]
        parts = [(view_segments, encode_view)]
        if "direction" in space.spaces:
            parts.append(([Segment("onehot", 4)], encode_direction))
        return vector_codec(parts)

    def board(self, env: gym.Env) -> tuple[int, int] | None:
        return int(env.unwrapped.height), int(env.unwrapped.width)

    def agent_cell(self, env: gym.Env) -> tuple[int, int] | None:
        x, y = env.unwrapped.agent_pos
        return int(y), int(x)

    def move(self, env: gym.Env, action: int, name: str) -> Move | None:
        if name != "forward":
            return None
        return self._FORWARD_BY_DIR[int(env.unwrapped.agent_dir)]

    def turn(self, env: gym.Env, action: int, name: str) -> tuple[Move, int] | None:
        if name not in ("left", "right"):
            return None
        return self._FORWARD_BY_DIR[int(env.unwrapped.agent_dir)], -1 if name == "left" else 1

    def legend(self) -> tuple[str, ...]:
        return (
            "red triangle: the agent, pointing the way it faces",
            "orange waves: lava (the catastrophe); green square: the goal; grey: walls",
            "straight arrow: forward; curved arrow: a quarter turn on the spot (left or right)",
        )


def adapter_for(env: gym.Env) -> EnvAdapter:
    """The adapter of an env's family, chosen by the class of the unwrapped env: its own
    `adapter` where it declares one (`DiscreteGridEnv`), else by the family it belongs to."""
    unwrapped = env.unwrapped
    own = getattr(unwrapped, "adapter", None)
    if isinstance(own, EnvAdapter):
        return own
    if isinstance(unwrapped, tuple(ToyTextGridAdapter.NAMES)):
        return ToyTextGridAdapter(env)
    if isinstance(unwrapped, TaxiEnv):
        return TaxiAdapter(env)
    if _is_minigrid(unwrapped):
        return MinigridAdapter()
    return EnvAdapter()


def _is_minigrid(env: gym.Env) -> bool:
    try:  # optional: an env of the family can only exist where minigrid is installed
        from minigrid.minigrid_env import MiniGridEnv
    except ImportError:
        return False
    return isinstance(env, MiniGridEnv)
