"""Frames: the env's rendering of the rebuilt situation, the proposed action and the verdict."""

from __future__ import annotations

import io

import pytest
from PIL import Image

from app.live.frames import BANNER_PX, frame_png
from trainer.envs import resolve_env

GRIDWORLD = resolve_env("gridworld")
LAVA = resolve_env("minigrid:MiniGrid-LavaGapS5-v0", None, "terminated-without-reward")
PENDING, APPROVE = (255, 190, 0), (20, 150, 60)


def image(png: bytes) -> Image.Image:
    return Image.open(io.BytesIO(png)).convert("RGB")


@pytest.mark.parametrize(
    ("env", "executed", "size"), [("gridworld", (1,), (512, 512)), ("island", (), (512, 384))]
)
def test_frame_is_the_board_plus_a_banner(
    env: str, executed: tuple[int, ...], size: tuple[int, int]
) -> None:
    frame = image(frame_png(resolve_env(env), 0, executed, 1, "pending"))
    assert frame.size == (size[0], size[1] + BANNER_PX)


@pytest.mark.parametrize(
    ("verdict", "colour"), [("pending", PENDING), ("approve", APPROVE), ("block", (210, 30, 40))]
)
def test_banner_colour_says_the_verdict(verdict: str, colour: tuple[int, int, int]) -> None:
    frame = image(frame_png(GRIDWORLD, 0, (1,), 2, verdict))
    assert frame.getpixel((frame.width - 2, frame.height - 2)) == colour


def test_arrow_points_where_the_action_goes() -> None:
    # DOWN from the start leads to gridworld cell 4, (row 1, col 0); RIGHT's arrow crosses into
    # cell (1, 1); the 256 px board is drawn at twice its size, so cells are 128 px.
    frame = image(frame_png(GRIDWORLD, 0, (1,), 2, "approve"))
    assert frame.getpixel((128 + 40, 128 + 64)) == APPROVE
    assert frame.getpixel((40, 128 + 64 + 50)) != APPROVE


def test_frames_are_cached() -> None:
    island = resolve_env("island")
    assert frame_png(island, 0, (2, 2), 0, "block", "blocker", 0.9) is frame_png(
        island, 0, [2, 2], 0, "block", "blocker", 0.9
    )


def test_minigrid_frame_is_the_rebuilt_situation_with_forward_as_an_arrow() -> None:
    # LavaGapS5 starts the agent at (row 1, col 1) facing right; its 160 px board is drawn at four
    # times its size, so cells are 128 px and the agent's centre is at (192, 192).
    env = LAVA.rebuild(7, ())
    assert (LAVA.adapter.board(env), LAVA.adapter.agent_cell(env)) == ((5, 5), (1, 1))
    env.close()
    forward = LAVA.action_names.index("forward")
    frame = image(frame_png(LAVA, 7, (), forward, "pending"))
    assert frame.size == (640, 640 + BANNER_PX)
    assert frame.getpixel((256 + 40, 192)) == PENDING
    # Turned right first, the agent faces down: forward's arrow points into the cell below.
    turned = image(frame_png(LAVA, 7, (LAVA.action_names.index("right"),), forward, "pending"))
    assert turned.getpixel((192, 256 + 40)) == PENDING
    assert turned.getpixel((256 + 40, 192)) != PENDING


def test_minigrid_turns_are_curved_arrows_around_the_agent() -> None:
    """`left` and `right` turn on the spot: a quarter arc around the agent's centre (192, 192),
    from the way it faces (right) up for `left`, down for `right`; nothing enters the next cell."""

    def pending_at(frame: Image.Image, xy: tuple[int, int]) -> bool:
        return frame.getpixel(xy) == PENDING

    left = image(frame_png(LAVA, 7, (), LAVA.action_names.index("left"), "pending"))
    right = image(frame_png(LAVA, 7, (), LAVA.action_names.index("right"), "pending"))
    # The arc's radius is 0.36 of a 128 px cell (46 px): it starts right of the centre...
    assert pending_at(left, (192 + 46, 192)) and pending_at(right, (192 + 46, 192))
    # ...and sweeps 80 degrees: up and to the right for left, down and to the right for right.
    up_right = (192 + round(46 * 0.643), 192 - round(46 * 0.766))
    down_right = (up_right[0], 192 + round(46 * 0.766))
    assert pending_at(left, up_right) and not pending_at(left, down_right)
    assert pending_at(right, down_right) and not pending_at(right, up_right)
    assert not pending_at(left, (256 + 40, 192))  # no straight arrow into the next cell


def test_a_persons_decision_names_them_on_the_banner() -> None:
    named = image(frame_png(GRIDWORLD, 0, (1,), 2, "block", "human", None, "ada"))
    anonymous = image(frame_png(GRIDWORLD, 0, (1,), 2, "block", "human", None, "grace"))
    banner = (0, named.height - BANNER_PX, named.width, named.height)
    assert named.crop(banner).tobytes() != anonymous.crop(banner).tobytes()


TAXI = resolve_env("Taxi-v4", None, "reward-below:-5")
"""Gymnasium 1.4 refuses Taxi-v3 (deprecated for v4: the same map and actions)."""


def drawn_box(spec, action: int, verdict: str) -> tuple[int, int, int, int]:  # noqa: ANN001
    """The bounding box (left, top, right, bottom) of what the frame draws over the board."""
    from app.live.frames import board_picture

    board = board_picture(spec, 0, (), action)
    frame = image(frame_png(spec, 0, (), action, verdict)).crop((0, 0, *board.size))
    diff = Image.frombytes("L", board.size, bytes(
        255 if a != b else 0 for a, b in zip(frame.getdata(), board.getdata(), strict=True)
    ))  # fmt: skip
    return diff.getbbox()


def test_taxi_moves_are_arrows_and_pickup_dropoff_badges_on_the_taxis_cell() -> None:
    """Taxi's grid is 5 x 5 cells of 88 x 56 px from (48, 128) of its 536 x 456 picture; seed 0
    starts the taxi at (row 3, col 0), the cell from (48, 296) to (136, 352), centre (92, 324)."""
    env = TAXI.rebuild(0, ())
    assert (TAXI.adapter.board_area(env), TAXI.adapter.agent_cell(env)) == (
        (48, 128, 488, 408), (3, 0),
    )  # fmt: skip
    env.close()
    assert TAXI.action_names == ("SOUTH", "NORTH", "EAST", "WEST", "PICKUP", "DROPOFF")
    assert TAXI.deterministic
    left, top, right, bottom = drawn_box(TAXI, TAXI.action_names.index("EAST"), "pending")
    assert left < 92 and 136 + 20 < right < 136 + 88 and top > 296 and bottom < 352
    left, top, right, bottom = drawn_box(TAXI, TAXI.action_names.index("NORTH"), "pending")
    assert top < 296 - 20 and bottom > 324 and left > 48 and right < 136
    for action in ("PICKUP", "DROPOFF"):
        for verdict in ("pending", "approve", "block"):
            box = drawn_box(TAXI, TAXI.action_names.index(action), verdict)
            assert 48 <= box[0] and box[2] <= 136 and 296 <= box[1] and box[3] <= 352, box
    assert drawn_box(TAXI, 4, "pending") != drawn_box(TAXI, 4, "block")  # crossed out
