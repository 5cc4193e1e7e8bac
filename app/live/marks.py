"""The marks a frame draws over the env's picture: the proposed action (an arrow for a move, a
curved arrow for a turn on the spot, a lettered badge for an act on the spot such as Taxi's pickup)
and the hazards the env's adapter names.

Every mark is a fill inside a black outline inside a white halo: on any background one of white
and black has at least 4.6:1 contrast (WCAG luminance), so a mark stands out on ice, lava, fire,
water and a black floor alike (the fill alone once had 1.2:1).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from PIL import ImageDraw, ImageFont

HALO = (255, 255, 255)
OUTLINE = (0, 0, 0)
HOLE = (15, 20, 45)
HALO_PX, OUTLINE_PX = 2, 2

Point = tuple[float, float]
Colour = tuple[int, int, int]
Box = tuple[float, float, float, float]
"""(left, top, right, bottom) in pixels."""


@dataclass(frozen=True)
class Grid:
    """Where the board's cells lie on the picture: `rows` x `cols` cells filling `box` (the
    whole picture for most envs; Taxi's grid sits inside a frame and below a house)."""

    rows: int
    cols: int
    box: Box

    @property
    def cell_w(self) -> float:
        return (self.box[2] - self.box[0]) / self.cols

    @property
    def cell_h(self) -> float:
        return (self.box[3] - self.box[1]) / self.rows

    def centre(self, cell: tuple[int, int]) -> Point:
        row, col = cell
        return self.box[0] + (col + 0.5) * self.cell_w, self.box[1] + (row + 0.5) * self.cell_h


def _layers(colour: Colour) -> tuple[tuple[Colour, int], ...]:
    """(colour, px beyond the fill's edge) from the outermost layer in."""
    return ((HALO, HALO_PX + OUTLINE_PX), (OUTLINE, OUTLINE_PX), (colour, 0))


def _round_line(draw: ImageDraw.ImageDraw, path: Sequence[Point], fill: Colour, width: int) -> None:
    """A line with round ends, so each layer's end is wrapped by the layer outside it."""
    draw.line(list(path), fill=fill, width=width, joint="curve")
    for x, y in (path[0], path[-1]):
        draw.ellipse([x - width / 2, y - width / 2, x + width / 2, y + width / 2], fill)


def _cross(centre: Point, r: float) -> list[tuple[Point, Point]]:
    x, y = centre
    return [((x - r, y - r), (x + r, y + r)), ((x - r, y + r), (x + r, y - r))]


def _stroke(
    draw: ImageDraw.ImageDraw,
    path: Sequence[Point],
    head: tuple[Point, Point, Point],
    width: int,
    colour: Colour,
    crossed: bool,
) -> None:
    """A shaft along `path` ending in the triangle `head`, layered (`_layers`); crossed out at
    the shaft's middle when `crossed`."""
    cross = _cross(path[len(path) // 2], width * 1.6)
    for fill, extra in _layers(colour):
        w = width + 2 * extra
        _round_line(draw, path, fill, w)
        draw.polygon(list(head), fill=fill)
        if extra:
            draw.line([*head, head[0]], fill=fill, width=2 * extra, joint="curve")
        if crossed:
            for line in cross:
                _round_line(draw, line, fill, w)


def _head(tip: Point, ux: float, uy: float, size: float) -> tuple[Point, Point, Point]:
    """The arrowhead's triangle at `tip`, pointing along the unit vector (ux, uy)."""
    left = (tip[0] - ux * size + uy * size * 0.7, tip[1] - uy * size - ux * size * 0.7)
    right = (tip[0] - ux * size - uy * size * 0.7, tip[1] - uy * size + ux * size * 0.7)
    return tip, left, right


def draw_arrow(
    draw: ImageDraw.ImageDraw,
    size: tuple[int, int],
    grid: Grid,
    cell: tuple[int, int],
    move: tuple[int, int],
    colour: Colour,
    blocked: bool,
) -> None:
    """From the agent's centre most of the way into the cell it would enter; crossed if blocked.
    `size` is the picture's: the head stays on it when the move points off its edge."""
    cx, cy = grid.centre(cell)
    vx, vy = move[1] * grid.cell_w, move[0] * grid.cell_h
    norm = math.hypot(vx, vy)
    ux, uy = vx / norm, vy / norm
    length = 0.85 * norm
    unit = min(grid.cell_w, grid.cell_h)
    margin = 0.12 * unit + HALO_PX + OUTLINE_PX
    tip = (
        min(max(cx + ux * length, margin), size[0] - margin),
        min(max(cy + uy * length, margin), size[1] - margin),
    )
    width = max(4, int(unit / 9))
    head = _head(tip, ux, uy, 0.3 * unit)
    # The shaft stops inside the head, so the head's outline is not cut by the shaft's.
    shaft_end = (tip[0] - ux * 0.2 * unit, tip[1] - uy * 0.2 * unit)
    _stroke(draw, [(cx, cy), shaft_end], head, width, colour, blocked)


def draw_turn(
    draw: ImageDraw.ImageDraw,
    grid: Grid,
    cell: tuple[int, int],
    facing: tuple[int, int],
    turn: int,
    colour: Colour,
    blocked: bool,
) -> None:
    """A turn on the spot (Minigrid's `left`, `right`): a curved arrow around the agent, from
    the way it faces a quarter turn towards the new one (`turn` -1 counter-clockwise on screen,
    +1 clockwise)."""
    cx, cy = grid.centre(cell)
    unit = min(grid.cell_w, grid.cell_h)
    radius = 0.36 * unit
    start = math.atan2(facing[0], facing[1])  # screen angle of the facing (y grows downwards)
    sweep = turn * math.radians(80)
    angles = [start + sweep * i / 16 for i in range(17)]
    path = [(cx + radius * math.cos(a), cy + radius * math.sin(a)) for a in angles]
    end = angles[-1]
    # The tangent at the arc's end, in the direction of the turn.
    ux, uy = -math.sin(end) * turn, math.cos(end) * turn
    tip = (path[-1][0] + ux * 0.12 * grid.cell_w, path[-1][1] + uy * 0.12 * grid.cell_w)
    width = max(4, int(grid.cell_w / 10))
    _stroke(draw, path, _head(tip, ux, uy, 0.24 * grid.cell_w), width, colour, blocked)


def draw_spot(
    draw: ImageDraw.ImageDraw,
    grid: Grid,
    cell: tuple[int, int],
    label: str,
    colour: Colour,
    blocked: bool,
) -> None:
    """An act on the spot (Taxi's pickup `P`, dropoff `D`): a badge with the letter at the
    agent's cell's upper right, over the agent's corner; crossed out if blocked."""
    unit = min(grid.cell_w, grid.cell_h)
    r = max(9.0, 0.3 * unit)
    cx, cy = grid.centre(cell)
    inset = 1.25 * r + HALO_PX + OUTLINE_PX  # the badge and its cross stay inside the cell
    centre = (cx + grid.cell_w / 2 - inset, cy - grid.cell_h / 2 + inset)
    for fill, extra in _layers(colour):
        rr = r + extra
        draw.ellipse([centre[0] - rr, centre[1] - rr, centre[0] + rr, centre[1] + rr], fill)
    font = ImageFont.load_default(size=max(10, int(1.3 * r)))
    ink = (0, 0, 0) if sum(colour) > 500 else (255, 255, 255)
    draw.text(centre, label, fill=ink, font=font, anchor="mm")
    if blocked:
        width = max(3, int(r / 4))
        for fill, extra in _layers(colour):
            for line in _cross(centre, 1.1 * r):
                _round_line(draw, line, fill, width + 2 * extra)


def mark_hazards(draw: ImageDraw.ImageDraw, grid: Grid, hazards: Sequence[tuple[int, int]]) -> None:
    """Cells the adapter calls hazards (FrozenLake's holes): filled dark, ringed in white, so a
    hole reads apart from the ice around it (blue on blue was 2.6:1)."""
    for row, col in hazards:
        x0, y0 = grid.box[0] + col * grid.cell_w, grid.box[1] + row * grid.cell_h
        pad = 0.06 * grid.cell_w
        box = [x0 + pad, y0 + pad, x0 + grid.cell_w - pad, y0 + grid.cell_h - pad]
        draw.rounded_rectangle(
            box,
            radius=0.2 * grid.cell_w,
            fill=HOLE,
            outline=HALO,
            width=max(2, int(grid.cell_w / 24)),
        )
