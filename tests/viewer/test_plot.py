"""The answers plot: one marker per answer, one line per keyframe, the slider cursor."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from data_schemas.sidecar import Keyframe, Query
from viewer.plot import answers_svg

SEC = 1_000_000_000
SVG = "{http://www.w3.org/2000/svg}"


def _q(k: int, answer: str) -> Query:
    return Query(t_ns=k * SEC, answer=answer, raw=answer, latency_ms=1.0)  # type: ignore[arg-type]


def test_markers_keyframe_lines_and_cursor():
    queries = [_q(0, "no"), _q(1, "yes"), _q(2, "unknown"), _q(3, "no")]
    kfs = [Keyframe(SEC, 50, "vlm"), Keyframe(3 * SEC, 150, "human")]
    root = ET.fromstring(answers_svg(queries, kfs, 0, 4 * SEC, cursor_ns=2 * SEC))
    circles = root.findall(f"{SVG}circle")
    assert [c.get("fill") for c in circles] == ["#c92a2a", "#2f9e44", "#868e96", "#c92a2a"]
    ys = [float(c.get("cy", "0")) for c in circles]
    assert ys[1] < ys[2] < ys[0] == ys[3]  # yes above unknown above no
    lines = root.findall(f"{SVG}line")
    assert len(lines) == 3  # two keyframes and the cursor
    assert lines[1].get("stroke-dasharray") is not None  # the human keyframe is dashed
    assert lines[0].get("x1") == circles[1].get("cx")  # the vlm keyframe sits on its query
    assert lines[2].get("x1") == circles[2].get("cx")  # the cursor at 2 s


def test_large_sidecars_are_thinned():
    queries = [_q(k, "yes" if k % 2 else "no") for k in range(50_000)]
    svg = answers_svg(queries, [], 0, 50_000 * SEC)
    assert len(svg) < 200_000
    ET.fromstring(svg)
