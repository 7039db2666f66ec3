"""Camera tiles: every camera of the episode as large as the cameras' panel allows, or one large.

viser shows a GUI image at its natural size (at most the panel's width), so a 128 px sim
camera stays a 128 px tile however much room there is. The tiles stay viser images (recorded
JPEG bytes go out as they are, no decode, no re-encode) and are sized by one style sheet,
sent in an HTML element of the cameras' tab: in the docked panel that holds the marker
`[data-bpp-cameras]`, images fill the panel's width, each at most 1/N of the window's height
(N cameras shown), letterboxed (`object-fit: contain`). The same sheet makes viser's own
"expand image" window (the icon on a hovered image) show the frame at that window's width
rather than its natural size; that window follows the slider like the tile does.

One camera large: key N (1-9) or the "Show" buttons hide the other tiles and widen the panel;
the same key again, or 0, or "All" shows them all again.

The selectors rely on viser 1.1.1's page (a docked panel is an element with
`data-dock-leaf`; the expand window is a Mantine modal): `tests/viewer/test_app.py` measures
the tiles in Chromium, so an upgrade that changes either fails there.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import viser

from data_schemas.images import encode_jpeg

#: The cameras' panel width with every camera shown, and with one shown large, CSS px.
PANEL_PX = 560
LARGE_PX = 900
#: Height the window loses to the panel's title, the Show buttons and the tab strip, px.
CHROME_PX = 150
#: Height of one tile's label line, px.
LABEL_PX = 26
ALL = "All"
PLACEHOLDER = np.full((48, 64, 3), 40, np.uint8)
_NO_FRAME_JPEG = encode_jpeg(np.full((48, 64, 3), 90, np.uint8), 70)


def set_jpeg(handle: viser.GuiImageHandle, data: bytes | None) -> None:
    """Show JPEG bytes as they are (no decode, no re-encode); equal bytes are not resent."""
    handle._format = "jpeg"
    handle._data = data if data is not None else _NO_FRAME_JPEG


def tile_css(n_shown: int) -> str:
    """The style sheet (and the marker it keys on) for `n_shown` tiles stacked in the panel."""
    n = max(1, n_shown)
    tile = (
        "width:100%;height:auto;object-fit:contain;background:#1a1b1e;"
        f"max-height:calc((100vh - {CHROME_PX}px) / {n} - {LABEL_PX}px)"
    )
    return (
        "<style>"
        f"[data-dock-leaf]:has([data-bpp-cameras]) img{{{tile}}}"
        ".mantine-Modal-body img[src^='blob:']"
        "{width:100%;height:auto;max-height:80vh;object-fit:contain}"
        "</style>"
        f'<span data-bpp-cameras="{n}" hidden></span>'
    )


def short_names(topics: Sequence[str]) -> list[str]:
    """Button text per camera: its topic's first path part when those are unique
    (`/cam_top/image/compressed` -> `cam_top`), else the whole topic."""
    firsts = [next((p for p in t.split("/") if p), t) for t in topics]
    return firsts if len(set(firsts)) == len(firsts) else list(topics)


def next_large(current: int, pressed: int, n_cameras: int) -> int | None:
    """Which camera (1-based, 0 = all) to show large after pressing `pressed` while
    `current` is: the same camera again shows all; None when there is no such camera."""
    if pressed > n_cameras:
        return None
    return 0 if pressed == current else pressed


class CameraTiles:
    """The camera images of one tab, in `tab` of the docked `panel`."""

    def __init__(self, gui: Any, tab: Any, panel: Any) -> None:
        self.gui = gui
        self.tab = tab
        self.panel = panel
        self.topics: list[str] = []
        self.images: dict[str, viser.GuiImageHandle] = {}
        #: camera shown large, 1-based; 0: all of them
        self.large = 0
        self._style: viser.GuiHtmlHandle | None = None
        self._buttons: viser.GuiButtonGroupHandle | None = None

    def rebuild(self, topics: Sequence[str]) -> None:
        """One tile per camera topic, all shown (a new episode)."""
        for h in self.images.values():
            h.remove()
        for old in (self._style, self._buttons):
            if old is not None:
                old.remove()
        self.topics, self.images, self.large = list(topics), {}, 0
        with self.tab:
            self._style = self.gui.add_html(tile_css(len(self.topics)))
            self._buttons = None
            if len(self.topics) > 1:
                self._buttons = self.gui.add_button_group(
                    "Show", [ALL, *short_names(self.topics)], hint="keys 1-9, 0: all"
                )
                self._buttons.on_click(self._on_button)
            for i, topic in enumerate(self.topics):
                self.images[topic] = self.gui.add_image(
                    PLACEHOLDER, label=self._label(i), format="jpeg"
                )
        self.panel.set_width(PANEL_PX)

    def _label(self, i: int) -> str:
        return f"{i + 1} · {self.topics[i]}" if len(self.topics) > 1 else self.topics[i]

    def _on_button(self, event: Any) -> None:
        value = event.target.value
        names = short_names(self.topics)
        if value == ALL:
            self.show(0)
        elif value in names:
            self.show(names.index(value) + 1, toggle=False)

    def show(self, pressed: int, toggle: bool = True) -> str | None:
        """Show camera `pressed` (1-based) large, or all for 0; pressing the camera shown
        large again shows all (`toggle`). Returns why not, or None."""
        n = len(self.topics)
        target = next_large(self.large, pressed, n) if toggle else pressed
        if target is None:
            return f"key {pressed}: this episode has {n} camera{'s' if n != 1 else ''}"
        self.large = target
        for i, topic in enumerate(self.topics):
            self.images[topic].visible = target in (0, i + 1)
        if self._style is not None:
            self._style.content = tile_css(1 if target else n)
        self.panel.set_width(LARGE_PX if target else PANEL_PX)
        return None

    def set_frame(self, topic: str, jpeg: bytes | None) -> None:
        h = self.images.get(topic)
        if h is not None:
            set_jpeg(h, jpeg)
