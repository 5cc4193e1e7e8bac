"""Line charts as inline SVG, drawn on the server from episode metrics (no JS chart library)."""

from __future__ import annotations

from collections.abc import Sequence
from html import escape

from markupsafe import Markup

WIDTH, HEIGHT = 420, 200
PAD_LEFT, PAD_RIGHT, PAD_TOP, PAD_BOTTOM = 44, 12, 26, 30


def _ticks(lo: float, hi: float) -> list[float]:
    if hi == lo:
        return [lo]
    return [lo + (hi - lo) * i / 4 for i in range(5)]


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
    for tick in _ticks(0.0, x_max):
        parts.append(
            f'<text class="tick" x="{sx(tick):.1f}" y="{HEIGHT - 12}" '
            f'text-anchor="middle">{tick:.0f}</text>'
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
