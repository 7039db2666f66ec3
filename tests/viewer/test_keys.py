"""Where the review hotkeys move the slider (pure functions; the browser test is in test_app)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from viewer import keys

SEC = 1_000_000_000
START = 7 * SEC


def test_every_design_hotkey_is_bound_once() -> None:
    bound = {(h.key, h.modifier) for h in keys.HOTKEYS}
    assert len(bound) == len(keys.HOTKEYS) == 10
    assert {h.shown for h in keys.HOTKEYS} == {
        "Space",
        "←",
        "→",
        "Shift+←",
        "Shift+→",
        "K",
        "Delete",
        "Backspace",
        "A",
        "N",
    }
    assert {h.action for h in keys.HOTKEYS if h.shown in ("Delete", "Backspace")} == {"delete"}
    html = keys.help_html()
    assert all(f"<kbd>{h.shown}</kbd>" in html for h in keys.HOTKEYS)


@given(
    gaps=st.lists(st.integers(11_000_000, 400_000_000), min_size=2, max_size=40),
    pick=st.integers(0, 10_000),
)
def test_a_frame_step_shows_the_adjacent_frame(gaps: list[int], pick: int) -> None:
    times = START + np.cumsum([0, *gaps]).astype(np.int64)
    i = pick % len(times)
    t = int(times[i])  # the slider on frame i
    for direction in (1, -1):
        pos = keys.frame_step(times, t, START, direction)
        j = i + direction
        if not 0 <= j < len(times):
            assert pos is None
            continue
        assert pos is not None
        shown = int(np.searchsorted(times, START + round(pos * 1e9), side="right")) - 1
        assert shown == j  # the frame on screen at the new position is the adjacent one


def test_keyframe_steps_skip_the_one_under_the_slider() -> None:
    kfs = [START + 2 * SEC, START + 5 * SEC, START + 5_123_000_000]
    assert keys.keyframe_step(kfs, 0.0, START, 1) == 2.0
    assert keys.keyframe_step(kfs, 2.0, START, 1) == 5.0
    assert keys.keyframe_step(kfs, 5.0, START, 1) == 5.13
    assert keys.keyframe_step(kfs, 5.13, START, 1) is None
    assert keys.keyframe_step(kfs, 5.13, START, -1) == 5.0
    assert keys.keyframe_step(kfs, 2.0, START, -1) is None
    assert keys.keyframe_step([], 1.0, START, 1) is None
