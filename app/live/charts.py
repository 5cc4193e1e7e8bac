"""Line charts as inline SVG, drawn on the server from episode metrics (no JS chart library).

One drawing routine serves the run page (one line) and the comparison page (one line per run,
with a legend under the plot).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from html import escape

from markupsafe import Markup

WIDTH, HEIGHT = 420, 200
PAD_LEFT, PAD_RIGHT, PAD_TOP, PAD_BOTTOM = 44, 12, 26, 30
LEGEND_ROW = 16
"""Height of one legend entry under the plot."""

PALETTE = ("#0072b2", "#d55e00", "#009e73", "#cc79a7", "#e69f00", "#56b4e9", "#444444")
"""Okabe and Ito's colour-blind-safe colours (less their yellow, too pale on white)."""
DASHES = ("", "6 3", "2 3")
"""Stroke patterns, so lines stay apart once the palette comes round again."""


@dataclass(frozen=True)
class Series:
    """One line of a chart.

    Attributes:
        points: (episode, value) pairs in episode order.
        colour: stroke colour.
        label: its legend entry; a chart draws a legend only when some series has one.
        key: names the series in the markup (`data-series`), e.g. the run id.
        dash: SVG `stroke-dasharray`; empty for a solid line.
    """

    points: Sequence[tuple[float, float]]
    colour: str = "#1f6fb2"
    label: str = ""
    key: str = ""
    dash: str = ""


def series_style(index: int) -> tuple[str, str]:
    """The (colour, dash) of the `index`-th series of a chart, distinct for 21 series."""
    colour = PALETTE[index % len(PALETTE)]
    dash = DASHES[(index // len(PALETTE)) % len(DASHES)]
    return colour, dash


def _ticks(lo: float, hi: float, count: int = 5, integer: bool = False) -> list[float]:
    """Round tick values (steps of 1, 2, 2.5 or 5 times a power of ten) covering [lo, hi]."""
    if hi <= lo:
        return [lo]
    raw = (hi - lo) / (count - 1)
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw)
    if integer:
        step = max(1.0, math.ceil(step))
    first = math.ceil(lo / step) * step
    return [first + i * step for i in range(int((hi - first) / step + 1e-9) + 1)]


def line_chart(
    points: Sequence[tuple[float, float]],
    title: str,
    x_max: float,
    colour: str = "#1f6fb2",
    y_range: tuple[float, float] | None = None,
    chart_id: str = "",
) -> Markup:
    """An SVG chart of one line of (episode, value) points; see `lines_chart`."""
    return lines_chart([Series(points, colour)], title, x_max, y_range, chart_id)


def lines_chart(
    series: Sequence[Series],
    title: str,
    x_max: float,
    y_range: tuple[float, float] | None = None,
    chart_id: str = "",
) -> Markup:
    """An SVG chart of several lines with axes from 0 to `x_max`, a titled frame and a legend.

    Args:
        series: the lines, drawn in order (later ones on top) and listed in the legend.
        title: shown above the plot (also the SVG's accessible name).
        x_max: right end of the x axis (the longest run's total episodes).
        y_range: fixed (low, high); by default the range of all the data, padded.
        chart_id: the element id, so a stream can swap the chart in place.
    """
    plot_w = WIDTH - PAD_LEFT - PAD_RIGHT
    plot_h = HEIGHT - PAD_TOP - PAD_BOTTOM
    labelled = [s for s in series if s.label]
    height = HEIGHT + (LEGEND_ROW * len(labelled) + 6 if labelled else 0)
    ys = [y for s in series for _, y in s.points]
    lo, hi = y_range if y_range else (min(ys, default=0.0), max(ys, default=1.0))
    if hi - lo < 1e-9:
        lo, hi = lo - 1.0, hi + 1.0
    # Widen the axis to round numbers, so the top and bottom gridlines are labelled.
    y_ticks = _ticks(lo, hi)
    step = y_ticks[1] - y_ticks[0] if len(y_ticks) > 1 else 1.0
    lo, hi = math.floor(lo / step + 1e-9) * step, math.ceil(hi / step - 1e-9) * step

    def sx(x: float) -> float:
        return PAD_LEFT + plot_w * x / max(x_max, 1.0)

    def sy(y: float) -> float:
        return PAD_TOP + plot_h * (1.0 - (y - lo) / (hi - lo))

    parts = [
        f'<svg id="{escape(chart_id)}" class="chart" viewBox="0 0 {WIDTH} {height}" '
        f'role="img" aria-label="{escape(title)}" xmlns="http://www.w3.org/2000/svg">',
        f'<text class="chart-title" x="{PAD_LEFT}" y="16">{escape(title)}</text>',
        f'<rect class="plot" x="{PAD_LEFT}" y="{PAD_TOP}" width="{plot_w}" height="{plot_h}"/>',
    ]
    for tick in _ticks(lo, hi):
        y = sy(tick)
        parts.append(
            f'<line class="grid" x1="{PAD_LEFT}" x2="{WIDTH - PAD_RIGHT}" '
            f'y1="{y:.1f}" y2="{y:.1f}"/><text class="tick" x="{PAD_LEFT - 6}" '
            f'y="{y + 4:.1f}" text-anchor="end">{tick:g}</text>'
        )
    for tick in _ticks(0.0, x_max, integer=True):
        parts.append(
            f'<text class="tick" x="{sx(tick):.1f}" y="{HEIGHT - 12}" '
            f'text-anchor="middle">{tick:g}</text>'
        )
    parts.append(
        f'<text class="tick" x="{WIDTH - PAD_RIGHT}" y="{HEIGHT - 1}" '
        'text-anchor="end">episode</text>'
    )
    stroke_width = 2 if len(series) == 1 else 1.5  # overlaid noisy lines need thinner strokes
    for s in series:
        if not s.points:
            continue
        attrs = (
            f'data-series="{escape(s.key)}" fill="none" stroke="{escape(s.colour)}" '
            f'stroke-width="{stroke_width}"'
            + (f' stroke-dasharray="{escape(s.dash)}"' if s.dash else "")
        )
        tip = f"<title>{escape(s.label)}</title>" if s.label else ""
        if len(s.points) == 1:  # a polyline of one point draws nothing: mark it
            ((x, y),) = s.points
            parts.append(
                f'<circle class="series" {attrs} cx="{sx(x):.1f}" cy="{sy(y):.1f}" r="2.5">'
                f"{tip}</circle>"
            )
            continue
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in s.points)
        parts.append(f'<polyline class="series" {attrs} points="{path}">{tip}</polyline>')
    if not ys:
        parts.append(
            f'<text class="empty" x="{PAD_LEFT + plot_w / 2}" y="{PAD_TOP + plot_h / 2}" '
            'text-anchor="middle">no data yet</text>'
        )
    for row, s in enumerate(labelled):
        y = HEIGHT + 6 + LEGEND_ROW * row + LEGEND_ROW / 2
        dash = f' stroke-dasharray="{escape(s.dash)}"' if s.dash else ""
        note = "" if s.points else " (no data yet)"
        parts.append(
            f'<g class="legend-entry" data-series="{escape(s.key)}">'
            f'<line class="swatch" x1="{PAD_LEFT}" x2="{PAD_LEFT + 22}" y1="{y:.1f}" '
            f'y2="{y:.1f}" stroke="{escape(s.colour)}" stroke-width="3"{dash}/>'
            f'<text class="legend-label" x="{PAD_LEFT + 30}" y="{y + 4:.1f}">'
            f"{escape(s.label + note)}</text></g>"
        )
    parts.append("</svg>")
    return Markup("".join(parts))
