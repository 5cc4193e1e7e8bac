"""Line charts as inline SVG, drawn on the server from episode metrics (no JS chart library)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from html import escape

from markupsafe import Markup

WIDTH, HEIGHT = 420, 200
PAD_LEFT, PAD_RIGHT, PAD_TOP, PAD_BOTTOM = 44, 12, 26, 30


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
    """An SVG line chart of (x, y) points with axes from 0 to `x_max` and a titled frame.

    Args:
        points: (episode, value) pairs in episode order.
        title: shown above the plot (also the SVG's accessible name).
        x_max: right end of the x axis (the run's total episodes).
        colour: line colour.
        y_range: fixed (low, high); by default the data's range, padded.
        chart_id: the element id, so a stream can swap the chart in place.
    """
    plot_w = WIDTH - PAD_LEFT - PAD_RIGHT
    plot_h = HEIGHT - PAD_TOP - PAD_BOTTOM
    ys = [y for _, y in points]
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
        f'<svg id="{escape(chart_id)}" class="chart" viewBox="0 0 {WIDTH} {HEIGHT}" '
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
    if points:
        path = " ".join(f"{sx(x):.1f},{sy(y):.1f}" for x, y in points)
        parts.append(
            f'<polyline class="series" fill="none" stroke="{colour}" stroke-width="2" '
            f'points="{path}"/>'
        )
    else:
        parts.append(
            f'<text class="empty" x="{PAD_LEFT + plot_w / 2}" y="{PAD_TOP + plot_h / 2}" '
            'text-anchor="middle">no data yet</text>'
        )
    parts.append("</svg>")
    return Markup("".join(parts))
