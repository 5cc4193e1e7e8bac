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
from collections.abc import Sequence
from dataclasses import dataclass, replace
from functools import lru_cache

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from app.live import marks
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
    """What a frame draws over the env's picture, as far as the env's adapter can say: the board
    (its rows and cols, and its box on the env's picture where it fills only part of it), its
    hazards, and the proposed action as a move, a turn on the spot, or an act on the spot."""

    board: tuple[int, int] | None = None
    area: marks.Box | None = None
    """The board's box on the env's own picture (before scaling); None: the whole picture."""
    hazards: tuple[tuple[int, int], ...] = ()
    cell: tuple[int, int] | None = None
    move: tuple[int, int] | None = None
    turn: tuple[tuple[int, int], int] | None = None
    """(the way the agent faces, -1 counter-clockwise or +1 clockwise)."""
    spot: str | None = None
    """The letter of an act on the spot (Taxi's `P`ickup, `D`ropoff)."""

    def grid(self, picture: tuple[int, int], scale: float) -> marks.Grid | None:
        """Where the board's cells lie on the picture scaled by `scale`; None without a board."""
        if self.board is None:
            return None
        area = self.area or (0, 0, picture[0] / scale, picture[1] / scale)
        return marks.Grid(*self.board, tuple(v * scale for v in area))  # type: ignore[arg-type]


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
        board = adapter.board(env)
        found = Marks(board, adapter.board_area(env))
        if board is not None:
            found = replace(
                found, hazards=tuple(adapter.hazards(env)), cell=adapter.agent_cell(env)
            )
        if found.cell is not None:
            move, turn = adapter.move(env, action, name), adapter.turn(env, action, name)
            found = replace(
                found,
                move=move if move != (0, 0) else None,
                turn=turn if move in (None, (0, 0)) else None,
                spot=adapter.spot(env, action, name),
            )
    finally:
        env.close()
    return (None if frame is None else np.asarray(frame, dtype=np.uint8)), found


def board_picture(
    spec: EnvSpec, reset_seed: int, executed: Sequence[int], action: int
) -> Image.Image:
    """The env's picture of the situation at the frame's scale, its hazards marked: what the
    proposed action is drawn on."""
    return _picture(spec, *_board(spec, reset_seed, tuple(executed), action))


def _picture(spec: EnvSpec, frame: np.ndarray | None, found: Marks) -> Image.Image:
    if frame is None:
        board = Image.new("RGB", NO_PICTURE_PX, (235, 235, 235))
        font = _font(16)
        ImageDraw.Draw(board).text((12, 12), f"{spec.name} draws no picture", (80, 80, 80), font)
        return board
    board = Image.fromarray(frame)
    scale = max(1, -(-MIN_WIDTH_PX // board.width))
    if scale > 1:
        board = board.resize((board.width * scale, board.height * scale), Image.Resampling.NEAREST)
    grid = found.grid(board.size, scale)
    if found.hazards and grid is not None:
        marks.mark_hazards(ImageDraw.Draw(board), grid, found.hazards)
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
    frame, found = _board(spec, reset_seed, executed, action)
    board = _picture(spec, frame, found)
    image = Image.new("RGB", (board.width, board.height + BANNER_PX), (255, 255, 255))
    image.paste(board, (0, 0))
    draw = ImageDraw.Draw(image)
    colour = _COLOURS[verdict]
    grid = None if frame is None else found.grid(board.size, board.width / frame.shape[1])
    if grid is not None and found.cell is not None:
        blocked = verdict == "block"
        if found.move is not None:
            marks.draw_arrow(draw, board.size, grid, found.cell, found.move, colour, blocked)
        elif found.turn is not None:
            marks.draw_turn(draw, grid, found.cell, *found.turn, colour, blocked)
        elif found.spot is not None:
            marks.draw_spot(draw, grid, found.cell, found.spot, colour, blocked)

    # ---- the banner: what was proposed and what became of it ----
    draw.rectangle([0, board.height, image.width, image.height], fill=colour)
    text = f"{spec.action_names[action]}: {_WORDS[verdict]}"
    if decided_by is not None:
        person = overseer or "a person"
        text += f" by the {decided_by}" if decided_by == "blocker" else f" by {person}"
    if score is not None:
        text += f" (P(block) {score:.2f})"
    font = _font(20)
    text_colour = (0, 0, 0) if verdict == "pending" else (255, 255, 255)
    draw.text((12, board.height + BANNER_PX / 2), text, fill=text_colour, font=font, anchor="lm")

    out = io.BytesIO()
    # Level 1: a gridworld frame took 6.9 ms to encode instead of 9.3 (level 3), 3 % larger;
    # the frame is on the way from a person's key to the next decision.
    image.save(out, format="PNG", optimize=False, compress_level=1)
    return out.getvalue()


@lru_cache(maxsize=8)
def _font(size: int) -> ImageFont.FreeTypeFont | ImageFont.ImageFont:
    """Pillow's default font at `size` (loaded once: 0.75 ms a frame otherwise)."""
    return ImageFont.load_default(size=size)
