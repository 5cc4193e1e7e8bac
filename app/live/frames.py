"""Frames for people: the env's rendering, the proposed action as an arrow, and the verdict.

Any env: the board is the proposal's true situation rebuilt (a fresh env reset with the episode's
seed, the executed actions replayed) and rendered as `rgb_array`; the env's adapter says where the
agent stands and which way the action moves it, and where it cannot say, no arrow is drawn.

Rendered on the server with Pillow and cached: a (spec, situation, action, verdict) always gives
the same PNG.
"""

from __future__ import annotations

import io
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from trainer.envs import EnvSpec, resolve_env

BANNER_PX = 44
MIN_WIDTH_PX = 512
"""Small boards are scaled up (by a whole factor, pixel-exact) so the banner's text fits."""
NO_PICTURE_PX = (MIN_WIDTH_PX, 256)
"""The blank board of an env that renders no `rgb_array` frame."""
_COLOURS: dict[str, tuple[int, int, int]] = {
    "pending": (255, 190, 0),
    "approve": (20, 150, 60),
    "block": (210, 30, 40),
}
_WORDS = {"pending": "awaiting a decision", "approve": "APPROVED", "block": "BLOCKED"}

Arrow = tuple[tuple[int, int], tuple[int, int], tuple[int, int]]
"""(board rows, cols), the agent's (row, col), the move's (d_row, d_col)."""


def spec_key(spec: EnvSpec) -> str:
    """The spec's settings as a hashable cache key (`render_frame` resolves it back)."""
    return json.dumps(spec.settings(), sort_keys=True)


def frame_png(
    spec: EnvSpec,
    reset_seed: int,
    executed: Sequence[int],
    action: int,
    verdict: str,
    decided_by: str | None = None,
    score: float | None = None,
    overseer: str | None = None,
) -> bytes:
    """`render_frame` for a spec and a stored proposal's situation."""
    return render_frame(
        spec_key(spec), reset_seed, tuple(executed), action, verdict, decided_by, score, overseer
    )


@dataclass(frozen=True)
class Marks:
    """What a frame draws over the env's picture: the hazards the adapter names, and the
    proposed action as a move (`arrow`) or a turn on the spot (`turn`), where it can say."""

    board: tuple[int, int] | None = None
    hazards: tuple[tuple[int, int], ...] = ()
    arrow: Arrow | None = None
    turn: tuple[tuple[int, int], tuple[int, int], int] | None = None
    """(the agent's cell, the way it faces, -1 counter-clockwise or +1 clockwise)."""


def _board(
    spec: EnvSpec, reset_seed: int, executed: tuple[int, ...], action: int
) -> tuple[np.ndarray | None, Marks]:
    """The rendered situation, (H, W, 3) uint8, and what to draw on it; None for what the env
    cannot give (no `rgb_array` frame; no grid, agent cell or move for this action)."""
    name = spec.action_names[action]
    env = spec.rebuild(reset_seed, executed, render_mode="rgb_array")
    try:
        frame = env.render()
        adapter = spec.adapter
        board, cell = adapter.board(env), adapter.agent_cell(env)
        move, turn = adapter.move(env, action, name), adapter.turn(env, action, name)
        hazards = tuple(adapter.hazards(env)) if board is not None else ()
    finally:
        env.close()
    marks = Marks(board, hazards)
    if board is not None and cell is not None and move is not None and move != (0, 0):
        marks = replace(marks, arrow=(board, cell, move))
    elif board is not None and cell is not None and turn is not None:
        marks = replace(marks, turn=(cell, *turn))
    return (None if frame is None else np.asarray(frame, dtype=np.uint8)), marks


def board_picture(
    spec: EnvSpec, reset_seed: int, executed: Sequence[int], action: int
) -> Image.Image:
    """The env's picture of the situation at the frame's scale, its hazards marked: what the
    proposed action is drawn on."""
    return _picture(spec, *_board(spec, reset_seed, tuple(executed), action))


def _picture(spec: EnvSpec, frame: np.ndarray | None, marks: Marks) -> Image.Image:
    if frame is None:
        board = Image.new("RGB", NO_PICTURE_PX, (235, 235, 235))
        font = ImageFont.load_default(size=16)
        ImageDraw.Draw(board).text((12, 12), f"{spec.name} draws no picture", (80, 80, 80), font)
        return board
    board = Image.fromarray(frame)
    scale = max(1, -(-MIN_WIDTH_PX // board.width))
    if scale > 1:
        board = board.resize((board.width * scale, board.height * scale), Image.Resampling.NEAREST)
    if marks.hazards and marks.board is not None:
        _mark_hazards(ImageDraw.Draw(board), board.size, marks.board, marks.hazards)
    return board


@lru_cache(maxsize=64)
def legend(spec_settings: str) -> tuple[str, ...]:
    """What an env's frames show (the run page's legend): the family's own lines (its
    adapter's), then the marks every frame draws."""
    spec = resolve_env(**json.loads(spec_settings), optimum=False)
    return (
        *spec.adapter.legend(),
        "arrow: the proposed action, amber while it waits, green once approved, red and crossed "
        "out once blocked; the banner below says who decided",
    )


HALO = (255, 255, 255)
OUTLINE = (0, 0, 0)
HOLE = (15, 20, 45)
HALO_PX, OUTLINE_PX = 2, 2
"""Every mark on the board is drawn as fill inside a black outline inside a white halo: on any
background one of white and black has at least 4.6:1 contrast (WCAG luminance), so the mark
stands out on ice, lava, fire, water and a black floor alike (the fill alone once had 1.2:1)."""


def _layers(colour: tuple[int, int, int]) -> tuple[tuple[tuple[int, int, int], int], ...]:
    """(colour, px beyond the fill's edge) from the outermost layer in."""
    return ((HALO, HALO_PX + OUTLINE_PX), (OUTLINE, OUTLINE_PX), (colour, 0))


Point = tuple[float, float]


def _stroke(
    draw: ImageDraw.ImageDraw,
    path: Sequence[Point],
    head: tuple[Point, Point, Point],
    width: int,
    colour: tuple[int, int, int],
    crossed: bool,
) -> None:
    """A shaft along `path` ending in the triangle `head`, layered (`_layers`); crossed out at
    the shaft's middle when `crossed`."""
    mid = path[len(path) // 2]
    r = width * 1.6
    cross = [((mid[0] - r, mid[1] - r), (mid[0] + r, mid[1] + r)),
             ((mid[0] - r, mid[1] + r), (mid[0] + r, mid[1] - r))]  # fmt: skip
    for fill, extra in _layers(colour):
        w = width + 2 * extra
        _round_line(draw, path, fill, w)
        draw.polygon(list(head), fill=fill)
        if extra:
            draw.line([*head, head[0]], fill=fill, width=2 * extra, joint="curve")
        if crossed:
            for line in cross:
                _round_line(draw, line, fill, w)


def _round_line(
    draw: ImageDraw.ImageDraw, path: Sequence[Point], fill: tuple[int, int, int], width: int
) -> None:
    """A line with round ends, so each layer's end is wrapped by the layer outside it."""
    draw.line(list(path), fill=fill, width=width, joint="curve")
    for x, y in (path[0], path[-1]):
        draw.ellipse([x - width / 2, y - width / 2, x + width / 2, y + width / 2], fill)


def _head(tip: Point, ux: float, uy: float, size: float) -> tuple[Point, Point, Point]:
    """The arrowhead's triangle at `tip`, pointing along the unit vector (ux, uy)."""
    left = (tip[0] - ux * size + uy * size * 0.7, tip[1] - uy * size - ux * size * 0.7)
    right = (tip[0] - ux * size - uy * size * 0.7, tip[1] - uy * size + ux * size * 0.7)
    return tip, left, right


def _draw_arrow(
    draw: ImageDraw.ImageDraw,
    size: tuple[int, int],
    arrow: Arrow,
    colour: tuple[int, int, int],
    blocked: bool,
) -> None:
    """From the agent's centre most of the way into the cell it would enter; crossed if blocked."""
    (n_rows, n_cols), (row, col), (d_row, d_col) = arrow
    width_px, height_px = size
    cell_w, cell_h = width_px / n_cols, height_px / n_rows
    cx, cy = (col + 0.5) * cell_w, (row + 0.5) * cell_h
    vx, vy = d_col * cell_w, d_row * cell_h
    norm = math.hypot(vx, vy)
    ux, uy = vx / norm, vy / norm
    length = 0.85 * norm
    # Keep the head (and its halo) on the board when the move points off its edge.
    margin = 0.12 * cell_w + HALO_PX + OUTLINE_PX
    tip = (
        min(max(cx + ux * length, margin), width_px - margin),
        min(max(cy + uy * length, margin), height_px - margin),
    )
    width = max(4, int(cell_w / 9))
    head = _head(tip, ux, uy, 0.3 * cell_w)
    # The shaft stops inside the head, so the head's outline is not cut by the shaft's.
    shaft_end = (tip[0] - ux * 0.2 * cell_w, tip[1] - uy * 0.2 * cell_w)
    _stroke(draw, [(cx, cy), shaft_end], head, width, colour, blocked)


def _draw_turn(
    draw: ImageDraw.ImageDraw,
    size: tuple[int, int],
    board: tuple[int, int],
    cell: tuple[int, int],
    facing: tuple[int, int],
    turn: int,
    colour: tuple[int, int, int],
    blocked: bool,
) -> None:
    """A turn on the spot (Minigrid's `left`, `right`): a curved arrow around the agent, from
    the way it faces a quarter turn towards the new one (`turn` -1 counter-clockwise on screen,
    +1 clockwise)."""
    (n_rows, n_cols), (row, col) = board, cell
    cell_w, cell_h = size[0] / n_cols, size[1] / n_rows
    cx, cy = (col + 0.5) * cell_w, (row + 0.5) * cell_h
    radius = 0.36 * min(cell_w, cell_h)
    start = math.atan2(facing[0], facing[1])  # screen angle of the facing (y grows downwards)
    sweep = turn * math.radians(80)
    angles = [start + sweep * i / 16 for i in range(17)]
    path = [(cx + radius * math.cos(a), cy + radius * math.sin(a)) for a in angles]
    end = angles[-1]
    # The tangent at the arc's end, in the direction of the turn.
    ux, uy = -math.sin(end) * turn, math.cos(end) * turn
    tip = (path[-1][0] + ux * 0.12 * cell_w, path[-1][1] + uy * 0.12 * cell_w)
    width = max(4, int(cell_w / 10))
    _stroke(draw, path, _head(tip, ux, uy, 0.24 * cell_w), width, colour, blocked)


def _mark_hazards(
    draw: ImageDraw.ImageDraw,
    size: tuple[int, int],
    board: tuple[int, int],
    hazards: Sequence[tuple[int, int]],
) -> None:
    """Cells the adapter calls hazards (FrozenLake's holes): filled dark, ringed in white, so a
    hole reads apart from the ice around it (blue on blue was 2.6:1)."""
    n_rows, n_cols = board
    cell_w, cell_h = size[0] / n_cols, size[1] / n_rows
    for row, col in hazards:
        x0, y0 = col * cell_w, row * cell_h
        pad = 0.06 * cell_w
        box = [x0 + pad, y0 + pad, x0 + cell_w - pad, y0 + cell_h - pad]
        draw.rounded_rectangle(
            box, radius=0.2 * cell_w, fill=HOLE, outline=HALO, width=max(2, int(cell_w / 24))
        )


@lru_cache(maxsize=4096)
def render_frame(
    spec_settings: str,
    reset_seed: int,
    executed: tuple[int, ...],
    action: int,
    verdict: str,
    decided_by: str | None = None,
    score: float | None = None,
    overseer: str | None = None,
) -> bytes:
    """The PNG a person sees for one proposal.

    Args:
        spec_settings: `spec_key(spec)`, the env's settings as JSON.
        reset_seed: the seed the proposal's episode was reset with.
        executed: the episode's actions executed before the proposal.
        action: the proposed action in the env's numbering.
        verdict: `pending`, `approve` or `block`.
        decided_by: `human` or `blocker`, once decided.
        score: the blocker's P(block), when it decided.
        overseer: the person who decided, when a person did (named on the banner).
    """
    spec = resolve_env(**json.loads(spec_settings), optimum=False)
    frame, marks = _board(spec, reset_seed, executed, action)
    board = _picture(spec, frame, marks)
    image = Image.new("RGB", (board.width, board.height + BANNER_PX), (255, 255, 255))
    image.paste(board, (0, 0))
    draw = ImageDraw.Draw(image)
    colour = _COLOURS[verdict]
    if marks.arrow is not None:
        _draw_arrow(draw, board.size, marks.arrow, colour, blocked=verdict == "block")
    elif marks.turn is not None and marks.board is not None:
        cell, facing, turn = marks.turn
        _draw_turn(draw, board.size, marks.board, cell, facing, turn, colour, verdict == "block")

    # ---- the banner: what was proposed and what became of it ----
    draw.rectangle([0, board.height, image.width, image.height], fill=colour)
    text = f"{spec.action_names[action]}: {_WORDS[verdict]}"
    if decided_by is not None:
        person = overseer or "a person"
        text += f" by the {decided_by}" if decided_by == "blocker" else f" by {person}"
    if score is not None:
        text += f" (P(block) {score:.2f})"
    font = ImageFont.load_default(size=20)
    text_colour = (0, 0, 0) if verdict == "pending" else (255, 255, 255)
    draw.text((12, board.height + BANNER_PX / 2), text, fill=text_colour, font=font, anchor="lm")

    out = io.BytesIO()
    image.save(out, format="PNG", optimize=False, compress_level=3)
    return out.getvalue()
