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
) -> bytes:
    """`render_frame` for a spec and a stored proposal's situation."""
    return render_frame(
        spec_key(spec), reset_seed, tuple(executed), action, verdict, decided_by, score
    )


def _board(
    spec: EnvSpec, reset_seed: int, executed: tuple[int, ...], action: int
) -> tuple[np.ndarray | None, Arrow | None]:
    """The rendered situation, (H, W, 3) uint8, and the arrow's geometry; None for what the env
    cannot give (no `rgb_array` frame; no grid, agent cell or move for this action)."""
    name = spec.action_names[action]
    env = spec.rebuild(reset_seed, executed, render_mode="rgb_array")
    try:
        frame = env.render()
        adapter = spec.adapter
        board, cell = adapter.board(env), adapter.agent_cell(env)
        move = adapter.move(env, action, name)
    finally:
        env.close()
    arrow = None
    if board is not None and cell is not None and move is not None and move != (0, 0):
        arrow = (board, cell, move)
    return (None if frame is None else np.asarray(frame, dtype=np.uint8)), arrow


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
    # Keep the head on the board when the move points off its edge.
    margin = 0.12 * cell_w
    tip = (
        min(max(cx + ux * length, margin), width_px - margin),
        min(max(cy + uy * length, margin), height_px - margin),
    )
    width = max(4, int(cell_w / 9))
    draw.line([(cx, cy), tip], fill=colour, width=width)
    head = 0.3 * cell_w
    # Two points back from the tip, either side of the shaft.
    left = (tip[0] - ux * head + uy * head * 0.7, tip[1] - uy * head - ux * head * 0.7)
    right = (tip[0] - ux * head - uy * head * 0.7, tip[1] - uy * head + ux * head * 0.7)
    draw.polygon([tip, left, right], fill=colour)
    if blocked:
        mx, my, r = (cx + tip[0]) / 2, (cy + tip[1]) / 2, 0.22 * cell_w
        for fill, w in (((255, 255, 255), width + 4), (colour, width)):
            draw.line([(mx - r, my - r), (mx + r, my + r)], fill=fill, width=w)
            draw.line([(mx - r, my + r), (mx + r, my - r)], fill=fill, width=w)


@lru_cache(maxsize=4096)
def render_frame(
    spec_settings: str,
    reset_seed: int,
    executed: tuple[int, ...],
    action: int,
    verdict: str,
    decided_by: str | None = None,
    score: float | None = None,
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
    """
    spec = resolve_env(**json.loads(spec_settings))
    frame, arrow = _board(spec, reset_seed, executed, action)
    if frame is None:
        board = Image.new("RGB", NO_PICTURE_PX, (235, 235, 235))
        font = ImageFont.load_default(size=16)
        ImageDraw.Draw(board).text((12, 12), f"{spec.name} draws no picture", (80, 80, 80), font)
    else:
        board = Image.fromarray(frame)
    scale = max(1, -(-MIN_WIDTH_PX // board.width))
    if scale > 1:
        board = board.resize((board.width * scale, board.height * scale), Image.Resampling.NEAREST)
    image = Image.new("RGB", (board.width, board.height + BANNER_PX), (255, 255, 255))
    image.paste(board, (0, 0))
    draw = ImageDraw.Draw(image)
    colour = _COLOURS[verdict]
    if arrow is not None and frame is not None:
        _draw_arrow(draw, board.size, arrow, colour, blocked=verdict == "block")

    # ---- the banner: what was proposed and what became of it ----
    draw.rectangle([0, board.height, image.width, image.height], fill=colour)
    text = f"{spec.action_names[action]}: {_WORDS[verdict]}"
    if decided_by is not None:
        text += f" by the {decided_by}" if decided_by == "blocker" else " by a person"
    if score is not None:
        text += f" (P(block) {score:.2f})"
    font = ImageFont.load_default(size=20)
    text_colour = (0, 0, 0) if verdict == "pending" else (255, 255, 255)
    draw.text((12, board.height + BANNER_PX / 2), text, fill=text_colour, font=font, anchor="lm")

    out = io.BytesIO()
    image.save(out, format="PNG", optimize=False, compress_level=3)
    return out.getvalue()
