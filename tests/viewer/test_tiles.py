"""Camera tiles: the style sheet, button names and which camera a digit key shows large
(the sizes in a real page are measured in test_app)."""

from __future__ import annotations

from hypothesis import given
from hypothesis import strategies as st

from viewer import tiles


def test_the_style_sheet_splits_the_window_height_among_the_cameras_shown():
    one, four = tiles.tile_css(1), tiles.tile_css(4)
    assert "[data-dock-leaf]:has([data-bpp-cameras]) img" in one
    assert "width:100%" in one and "object-fit:contain" in one
    assert f"(100vh - {tiles.CHROME_PX}px) / 1 -" in one
    assert f"(100vh - {tiles.CHROME_PX}px) / 4 -" in four
    assert "data-bpp-cameras" in four  # the marker the selector keys on
    assert tiles.tile_css(0) == one


def test_button_names_are_short_when_unique():
    assert tiles.short_names(["/cam_top/image/compressed", "/cam_wrist/image/compressed"]) == [
        "cam_top",
        "cam_wrist",
    ]
    same = ["/left/image", "/left/depth"]
    assert tiles.short_names(same) == same
    assert tiles.short_names(["observation.images.top"]) == ["observation.images.top"]


@given(st.integers(0, 9), st.integers(0, 9), st.integers(1, 9))
def test_a_digit_shows_that_camera_and_again_shows_all(current, pressed, n):
    current = min(current, n)
    got = tiles.next_large(current, pressed, n)
    if pressed > n:
        assert got is None
    elif pressed == current:
        assert got == 0
    else:
        assert got == pressed
