"""The answers-over-time plot: an SVG of yes/no/unknown per query with keyframe lines.

Pure functions producing markup for viser's HTML element (no plotting library: the plot is
a few hundred shapes and must redraw on every slider move). Every text placed in the SVG
is generated here from numbers, never from file contents.
"""

from __future__ import annotations

from collections.abc import Sequence

from data_schemas.sidecar import Keyframe, Query

LEVEL = {"yes": 0.0, "unknown": 0.5, "no": 1.0}  # fraction of the plot height from the top
COLOR = {"yes": "#2f9e44", "no": "#c92a2a", "unknown": "#868e96"}
KEYFRAME_COLOR = {"vlm": "#f08c00", "human": "#1c7ed6"}
#: Beyond this many queries the answer line is thinned (the plot is ~400 px wide anyway).
MAX_POINTS = 2000


def _x(t_ns: int, start_ns: int, end_ns: int, left: float, width: float) -> float:
    span = max(1, end_ns - start_ns)
    return left + width * min(1.0, max(0.0, (t_ns - start_ns) / span))


LEFT, RIGHT, TOP, BOTTOM = 46.0, 8.0, 8.0, 22.0


def answers_svg(
    queries: Sequence[Query],
    keyframes: Sequence[Keyframe],
    start_ns: int,
    end_ns: int,
    cursor_ns: int | None = None,
    width: int = 420,
    height: int = 120,
) -> str:
    """SVG markup of the answers over time.

    `queries`, `keyframes`: from the sidecar; times ns on the episode clock. The answer line
    steps between levels yes (top), unknown (middle), no (bottom); vlm keyframes are solid
    orange lines, human ones dashed blue; `cursor_ns` (the slider) is a thin black line.
    The same as `answers_base(...) + cursor_svg(...)`: a caller that redraws only the
    cursor (every slider move) keeps the base.
    """
    base = answers_base(queries, keyframes, start_ns, end_ns, width, height)
    return base + cursor_svg(cursor_ns, start_ns, end_ns, width, height)


def cursor_svg(
    cursor_ns: int | None, start_ns: int, end_ns: int, width: int = 420, height: int = 120
) -> str:
    """The end of the plot's markup: the slider's line at `cursor_ns` (none for None)."""
    if cursor_ns is None:
        return "</svg>"
    pw, ph = width - LEFT - RIGHT, height - TOP - BOTTOM
    x = _x(cursor_ns, start_ns, end_ns, LEFT, pw)
    return (
        f'<line x1="{x:.1f}" y1="{TOP - 4}" x2="{x:.1f}" y2="{TOP + ph + 4}" '
        'stroke="#212529" stroke-width="1"/></svg>'
    )


def answers_base(
    queries: Sequence[Query],
    keyframes: Sequence[Keyframe],
    start_ns: int,
    end_ns: int,
    width: int = 420,
    height: int = 120,
) -> str:
    """The plot's markup up to the cursor (open: `cursor_svg` closes it)."""
    left, right, top, bottom = LEFT, RIGHT, TOP, BOTTOM
    pw, ph = width - left - right, height - top - bottom
    parts = [
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
        f'viewBox="0 0 {width} {height}" role="img" aria-label="answers over time" '
        'style="font: 10px sans-serif">',
        f'<rect x="{left}" y="{top}" width="{pw}" height="{ph}" fill="#f8f9fa" stroke="#ced4da"/>',
    ]
    for name, lv in LEVEL.items():
        y = top + ph * lv
        parts.append(
            f'<text x="{left - 4}" y="{y + 3:.1f}" text-anchor="end" '
            f'fill="{COLOR[name]}">{name}</text>'
        )
    dur_s = (end_ns - start_ns) / 1e9
    for frac in (0.0, 0.25, 0.5, 0.75, 1.0):
        x = left + pw * frac
        parts.append(
            f'<text x="{x:.1f}" y="{height - 8}" text-anchor="middle" '
            f'fill="#495057">{dur_s * frac:.1f}s</text>'
        )
    stride = max(1, len(queries) // MAX_POINTS)
    shown = list(queries[::stride])
    if shown:
        pts: list[str] = []
        pts_y = 0.0
        for i, q in enumerate(shown):
            x = _x(q.t_ns, start_ns, end_ns, left, pw)
            y = top + ph * LEVEL[q.answer]
            if i:
                pts.append(f"L{x:.1f},{pts_y:.1f}")
            pts.append(("M" if not i else "L") + f"{x:.1f},{y:.1f}")
            pts_y = y
        parts.append(f'<path d="{" ".join(pts)}" fill="none" stroke="#adb5bd" stroke-width="1"/>')
        if len(shown) <= 600:
            for q in shown:
                x = _x(q.t_ns, start_ns, end_ns, left, pw)
                y = top + ph * LEVEL[q.answer]
                parts.append(
                    f'<circle cx="{x:.1f}" cy="{y:.1f}" r="2.2" fill="{COLOR[q.answer]}"/>'
                )
    for k in keyframes:
        x = _x(k.t_ns, start_ns, end_ns, left, pw)
        dash = ' stroke-dasharray="4,2"' if k.source == "human" else ""
        parts.append(
            f'<line x1="{x:.1f}" y1="{top}" x2="{x:.1f}" y2="{top + ph}" '
            f'stroke="{KEYFRAME_COLOR[k.source]}" stroke-width="2"{dash}>'
            f"<title>keyframe ({k.source}) step {k.step}</title></line>"
        )
    return "".join(parts)


def legend_html() -> str:
    """A one-line legend for the plot."""
    items = [f'<span style="color:{COLOR[a]}">● {a}</span>' for a in ("yes", "no", "unknown")]
    items += [
        f'<span style="color:{KEYFRAME_COLOR["vlm"]}">│ vlm keyframe</span>',
        f'<span style="color:{KEYFRAME_COLOR["human"]}">┆ human keyframe</span>',
    ]
    return '<div style="font: 11px sans-serif">' + " &nbsp; ".join(items) + "</div>"
