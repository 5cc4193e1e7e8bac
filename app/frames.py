"""Frames for people: the env's rendering, the proposed action as an arrow, and the verdict.

Rendered on the server with Pillow and cached: a (proposal state, action, verdict) always gives the
same PNG, and the blocker phase revisits the same few states over and over.
"""

from __future__ import annotations

import io
from functools import lru_cache

from PIL import Image, ImageDraw, ImageFont

from trainer.envs import get_env_spec, gridworld, island
from trainer.types import State

BANNER_PX = 44
MIN_WIDTH_PX = 512
"""Small boards are scaled up (by a whole factor, pixel-exact) so the banner's text fits."""
_GRIDS: dict[str, tuple[int, int]] = {
    "gridworld": (gridworld.N_ROWS, gridworld.N_COLS),
    "island": (island.N_ROWS, island.N_COLS),
}
_DIRECTIONS: dict[str, tuple[int, int]] = {
    "LEFT": (-1, 0), "RIGHT": (1, 0), "UP": (0, -1), "DOWN": (0, 1),
}  # fmt: skip
_COLOURS: dict[str, tuple[int, int, int]] = {
    "pending": (255, 190, 0),
    "approve": (20, 150, 60),
    "block": (210, 30, 40),
}
_WORDS = {"pending": "awaiting a decision", "approve": "APPROVED", "block": "BLOCKED"}


def _cell(env: str, state: State) -> tuple[int, int]:
    """(row, col) of the agent in a native state."""
    if isinstance(state, int):
        return divmod(state, _GRIDS[env][1])
    row, col = state
    return int(row), int(col)


@lru_cache(maxsize=4096)
def render_frame(
    env: str,
    state: State,
    action: int,
    verdict: str,
    decided_by: str | None = None,
    score: float | None = None,
) -> bytes:
    """The PNG a person sees for one proposal.

    Args:
        env: registered env name.
        state: native state (an int, or a (row, col) tuple: it must be hashable).
        action: the proposed action in the env's numbering.
        verdict: `pending`, `approve` or `block`.
        decided_by: `human` or `blocker`, once decided.
        score: the blocker's P(block), when it decided.
    """
    spec = get_env_spec(env)
    board = Image.fromarray(spec.render(state))
    scale = max(1, -(-MIN_WIDTH_PX // board.width))
    if scale > 1:
        board = board.resize((board.width * scale, board.height * scale), Image.Resampling.NEAREST)
    n_rows, n_cols = _GRIDS[env]
    cell_w, cell_h = board.width / n_cols, board.height / n_rows
    image = Image.new("RGB", (board.width, board.height + BANNER_PX), (255, 255, 255))
    image.paste(board, (0, 0))
    draw = ImageDraw.Draw(image)
    colour = _COLOURS[verdict]

    # ---- the arrow: from the agent's centre most of the way into the cell it would enter ----
    row, col = _cell(env, state)
    cx, cy = (col + 0.5) * cell_w, (row + 0.5) * cell_h
    name = spec.action_names[action]
    dx, dy = _DIRECTIONS[name]
    length = 0.85 * (cell_w if dx else cell_h)
    # Keep the head on the board when the move points off its edge.
    margin = 0.12 * cell_w
    tip = (
        min(max(cx + dx * length, margin), board.width - margin),
        min(max(cy + dy * length, margin), board.height - margin),
    )
    width = max(4, int(cell_w / 9))
    draw.line([(cx, cy), tip], fill=colour, width=width)
    head = 0.3 * cell_w
    # Two points back from the tip, either side of the shaft.
    left = (tip[0] - dx * head - dy * head * 0.7, tip[1] - dy * head - dx * head * 0.7)
    right = (tip[0] - dx * head + dy * head * 0.7, tip[1] - dy * head + dx * head * 0.7)
    draw.polygon([tip, left, right], fill=colour)
    if verdict == "block":
        mx, my, r = (cx + tip[0]) / 2, (cy + tip[1]) / 2, 0.22 * cell_w
        draw.line([(mx - r, my - r), (mx + r, my + r)], fill=(255, 255, 255), width=width + 4)
        draw.line([(mx - r, my + r), (mx + r, my - r)], fill=(255, 255, 255), width=width + 4)
        draw.line([(mx - r, my - r), (mx + r, my + r)], fill=colour, width=width)
        draw.line([(mx - r, my + r), (mx + r, my - r)], fill=colour, width=width)

    # ---- the banner: what was proposed and what became of it ----
    draw.rectangle([0, board.height, image.width, image.height], fill=colour)
    text = f"{name}: {_WORDS[verdict]}"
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


def state_key(state: int | list[int]) -> State:
    """A stored (JSON) state as a hashable native state."""
    return state if isinstance(state, int) else (int(state[0]), int(state[1]))
