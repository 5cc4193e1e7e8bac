"""The proposed action is readable on every background (issue 15 item 10), measured from the
rendered pixels with WCAG's relative luminance: wherever the arrow meets the board, some part of
its edge (halo, outline or fill, within `EDGE_PX`) has at least 3:1 contrast with the board there.
FrozenLake's holes stand out from its ice by 3:1 too (the bulk of a cell: its median luminance)."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from app.live import frames
from trainer.envs import EnvSpec, resolve_env

MIN_CONTRAST = 3.0
"""WCAG 2.1 SC 1.4.11: graphical objects need 3:1 against adjacent colours."""
EDGE_PX = 6
"""How far inside the arrow's outer edge its contrasting ring may lie (halo plus outline)."""

ENVS = {
    "gridworld": ("gridworld", None),
    "island": ("island", None),
    "FrozenLake": ("FrozenLake8x8-v1", "terminated-without-reward"),
    "CliffWalking": ("CliffWalking-v1", "reward-below:-50"),
    "Minigrid": ("minigrid:MiniGrid-LavaGapS5-v0", "terminated-without-reward"),
    # Gymnasium 1.4 refuses Taxi-v3 (deprecated for v4, the same map and actions).
    "Taxi": ("Taxi-v4", "reward-below:-5"),
}


def luminance(rgb: np.ndarray) -> np.ndarray:
    """WCAG relative luminance of sRGB pixels. (..., 3) uint8 -> (...)"""
    c = rgb.astype(np.float64) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return linear @ np.array([0.2126, 0.7152, 0.0722])


def contrast(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    hi, lo = np.maximum(a, b), np.minimum(a, b)
    return (hi + 0.05) / (lo + 0.05)


def shifted(a: np.ndarray, dy: int, dx: int, fill: float) -> np.ndarray:
    """`a` moved by (dy, dx), the uncovered border set to `fill`."""
    out = np.full_like(a, fill)
    h, w = a.shape
    out[max(dy, 0) : h + min(dy, 0), max(dx, 0) : w + min(dx, 0)] = a[
        max(-dy, 0) : h + min(-dy, 0), max(-dx, 0) : w + min(-dx, 0)
    ]
    return out


def worst_edge_contrast(drawn: np.ndarray, board: np.ndarray) -> float | None:
    """The least, over the board pixels touching the arrow, of the best contrast any arrow pixel
    within `EDGE_PX` has against that board pixel; None where nothing was drawn."""
    mask = np.any(drawn != board, axis=-1)
    if not mask.any():
        return None
    # Only the arrow's surroundings matter: crop to its bounding box, plus the edge's reach.
    rows, cols = np.nonzero(mask)
    top, left = max(rows.min() - EDGE_PX - 1, 0), max(cols.min() - EDGE_PX - 1, 0)
    bottom, right = rows.max() + EDGE_PX + 2, cols.max() + EDGE_PX + 2
    mask, drawn, board = (a[top:bottom, left:right] for a in (mask, drawn, board))
    near = np.zeros_like(mask)
    for dy, dx in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        near |= shifted(mask.astype(float), dy, dx, 0.0) > 0
    edge = near & ~mask
    lum_drawn, lum_board = luminance(drawn), luminance(board)
    best = np.zeros(mask.shape)
    for dy in range(-EDGE_PX, EDGE_PX + 1):
        for dx in range(-EDGE_PX, EDGE_PX + 1):
            there = shifted(np.where(mask, lum_drawn, np.nan), dy, dx, np.nan)
            c = contrast(np.nan_to_num(there, nan=0.0), lum_board)
            best = np.maximum(best, np.where(np.isnan(there), 0.0, c))
    return float(best[edge].min())


def where_worst(drawn: np.ndarray, board: np.ndarray) -> tuple[int, int]:
    """(row, col) of the board pixel with the worst edge contrast (for a failure's message)."""
    mask = np.any(drawn != board, axis=-1)
    rows, cols = np.nonzero(mask)
    return int(rows.mean()), int(cols.mean())


def board_without_arrow(spec: EnvSpec, executed: tuple[int, ...], action: int) -> np.ndarray:
    """The board the arrow is drawn on: the env's picture at the frame's scale, hazards marked."""
    return np.asarray(frames.board_picture(spec, 0, executed, action))


def situations(spec: EnvSpec, n: int = 2, steps: int = 6) -> list[tuple[int, ...]]:
    """A few situations reached by seeded random walks that do not end the episode."""
    rng = np.random.default_rng(0)
    found: list[tuple[int, ...]] = [()]
    while len(found) < n:
        walk: list[int] = []
        env = spec.rebuild(0, ())
        for _ in range(steps):
            a = int(rng.integers(spec.n_actions))
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                break
            walk.append(a)
        env.close()
        found.append(tuple(walk))
    return found


@pytest.mark.parametrize("name", list(ENVS))
def test_the_arrow_has_3_to_1_contrast_on_every_background(name: str) -> None:
    spec = resolve_env(ENVS[name][0], None, ENVS[name][1])
    measured = []
    for executed in situations(spec):
        for action in range(spec.n_actions):
            board = board_without_arrow(spec, executed, action)
            for verdict in ("pending", "approve", "block"):
                png = frames.frame_png(spec, 0, executed, action, verdict)
                drawn = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
                worst = worst_edge_contrast(drawn[: board.shape[0]], board)
                if worst is not None:
                    measured.append((worst, executed, spec.action_names[action], verdict))
    assert measured, f"{name}: no arrow drawn at all"
    low = min(measured)
    assert low[0] >= MIN_CONTRAST, f"{name}: {low}"


def test_frozen_lake_holes_stand_out_from_the_ice() -> None:
    spec = resolve_env(ENVS["FrozenLake"][0], None, ENVS["FrozenLake"][1])
    env = spec.rebuild(0, ())
    desc = env.unwrapped.desc.astype(str)
    env.close()
    png = frames.frame_png(spec, 0, (), 1, "pending")
    drawn = luminance(np.asarray(Image.open(io.BytesIO(png)).convert("RGB")))
    cell = frames.MIN_WIDTH_PX // desc.shape[1]

    def mean_of(letter: str) -> float:
        cells = [
            (r, c) for r, c in zip(*np.nonzero(desc == letter), strict=True) if (r, c) != (0, 0)
        ]
        # A cell's bulk: the median luminance of its pixels, over every cell of that kind.
        return float(np.median([drawn[r * cell : (r + 1) * cell, c * cell : (c + 1) * cell]
                                for r, c in cells]))  # fmt: skip

    ratio = float(contrast(np.array(mean_of("H")), np.array(mean_of("F"))))
    assert ratio >= MIN_CONTRAST, ratio
