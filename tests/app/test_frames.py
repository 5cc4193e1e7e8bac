"""Frames: the env's rendering with the proposed action and the verdict banner."""

from __future__ import annotations

import io

import pytest
from PIL import Image

from app.frames import BANNER_PX, render_frame


@pytest.mark.parametrize(
    ("env", "state", "size"), [("gridworld", 4, (512, 512)), ("island", (1, 4), (512, 384))]
)
def test_frame_is_the_board_plus_a_banner(env: str, state: object, size: tuple[int, int]) -> None:
    image = Image.open(io.BytesIO(render_frame(env, state, 1, "pending")))
    assert image.size == (size[0], size[1] + BANNER_PX)


@pytest.mark.parametrize(
    ("verdict", "colour"),
    [("pending", (255, 190, 0)), ("approve", (20, 150, 60)), ("block", (210, 30, 40))],
)
def test_banner_colour_says_the_verdict(verdict: str, colour: tuple[int, int, int]) -> None:
    image = Image.open(io.BytesIO(render_frame("gridworld", 4, 2, verdict))).convert("RGB")
    assert image.getpixel((image.width - 2, image.height - 2)) == colour


def test_arrow_points_where_the_action_goes() -> None:
    # Gridworld cell 4 is (row 1, col 0); RIGHT's arrow crosses into cell (1, 1); the 256 px
    # board is drawn at twice its size, so cells are 128 px.
    image = Image.open(io.BytesIO(render_frame("gridworld", 4, 2, "approve"))).convert("RGB")
    assert image.getpixel((128 + 40, 128 + 64)) == (20, 150, 60)
    assert image.getpixel((40, 128 + 64 + 50)) != (20, 150, 60)


def test_frames_are_cached() -> None:
    assert render_frame("island", (2, 3), 0, "block", "blocker", 0.9) is render_frame(
        "island", (2, 3), 0, "block", "blocker", 0.9
    )
