"""Where the review hotkeys move the slider (pure functions; the browser test is in test_app)."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from viewer import keys

SEC = 1_000_000_000
START = 7 * SEC


def test_every_design_hotkey_is_bound_once() -> None:
    bound = [(h.key, h.modifier) for h in keys.HOTKEYS]
    assert len(set(bound)) == len(bound)  # no key does two things
    design = {"Space", "←", "→", "Shift+←", "Shift+→", "K", "Delete", "Backspace", "A", "N"}
    assert design <= {h.shown for h in keys.HOTKEYS}
    assert {h.action for h in keys.HOTKEYS if h.shown in ("Delete", "Backspace")} == {"delete"}
    html = keys.help_html()
    assert all(f"<kbd>{h.shown}</kbd>" in html for h in keys.HOTKEYS if h.listed)


def test_undo_help_and_camera_keys_are_bound() -> None:
    by_action = {}
    for h in keys.HOTKEYS:
        by_action.setdefault(h.action, []).append(h)
    ((undo,),) = [by_action["undo"]]
    assert (undo.key, undo.modifier, undo.shown) == ("Z", "cmd/ctrl", "Ctrl+Z")
    assert {(h.key, h.modifier) for h in by_action["help"]} == {("?", None), ("?", "shift")}
    assert [h.key for h in by_action["close_help"]] == ["escape"]
    cams = sorted((h.camera, h.key) for h in by_action["show_camera"])
    assert cams == [(i, str(i)) for i in range(keys.MAX_CAMERA_KEYS + 1)]
    html = keys.help_html()
    for shown in ("Ctrl+Z", "?", "Esc", "0", keys.CAMERA_ROW[0]):
        assert f"<kbd>{shown}</kbd>" in html
    assert html.count("<tr>") == sum(h.listed for h in keys.HOTKEYS) + 1  # + the 1-9 row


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
