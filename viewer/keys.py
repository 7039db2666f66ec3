"""Review hotkeys: the key table (docs/design.md, "Review hotkeys") and where each move lands.

The targets are pure functions of the slider position, frame times and keyframe times, so
they are tested without a browser; `viewer.app` registers the table with viser's
`gui.add_command(label, hotkey=..., modifier=...)`, lists it in the page and shows it as an
overlay on `?`.

Beyond the review keys above: Ctrl+Z (Cmd+Z) undoes this tab's last edit as a new saved
revision, 1-9 show one camera large (the same key again, or 0, shows them all), `?` the key overlay
and Escape closes it. viser's `HotkeyKey` names no `?` key; the page's matcher (Mantine's
`useHotkeys`) compares the key's character, so `?` is passed through as it is (both with and
without Shift, since keyboards differ in whether `?` needs it).

Slider positions are seconds from the episode start on the slider's 0.01 s grid. A frame or
keyframe at time t is reached at the first grid point at or after t, so the frame shown there
(the newest at or before the slider time) is that one.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal, cast

import numpy as np

Action = Literal[
    "play_pause",
    "prev_frame",
    "next_frame",
    "prev_keyframe",
    "next_keyframe",
    "add",
    "delete",
    "accept",
    "next_unreviewed",
    "undo",
    "show_camera",
    "help",
    "close_help",
]
Key = Literal[
    "space",
    "arrowleft",
    "arrowright",
    "K",
    "delete",
    "backspace",
    "A",
    "N",
    "Z",
    "0",
    "1",
    "2",
    "3",
    "4",
    "5",
    "6",
    "7",
    "8",
    "9",
    "?",
    "escape",
]
#: Cameras reachable by a digit key (1-9).
MAX_CAMERA_KEYS = 9
#: The slider's resolution, ns (0.01 s).
GRID_NS = 10_000_000


@dataclass(frozen=True)
class Hotkey:
    """One binding: viser's key and modifier names, and how the page shows it.

    `camera`: for `show_camera`, which camera (1-based; 0 = all of them)."""

    action: Action
    label: str
    key: Key
    modifier: Literal["shift", "cmd/ctrl"] | None
    shown: str
    camera: int = 0
    #: shown in the key table (False for a second binding of a row already listed)
    listed: bool = True


HOTKEYS: tuple[Hotkey, ...] = (
    Hotkey("play_pause", "Play / pause", "space", None, "Space"),
    Hotkey("prev_frame", "Previous frame", "arrowleft", None, "←"),
    Hotkey("next_frame", "Next frame", "arrowright", None, "→"),
    Hotkey("prev_keyframe", "Previous keyframe", "arrowleft", "shift", "Shift+←"),
    Hotkey("next_keyframe", "Next keyframe", "arrowright", "shift", "Shift+→"),
    Hotkey("add", "Add keyframe at the slider", "K", None, "K"),
    Hotkey("delete", "Delete the nearest keyframe", "delete", None, "Delete"),
    # Mac laptops have no Delete key (fn+Backspace is one): Backspace does the same.
    Hotkey("delete", "Delete the nearest keyframe", "backspace", None, "Backspace"),
    Hotkey("accept", "Accept the episode", "A", None, "A"),
    Hotkey("next_unreviewed", "Next unreviewed episode", "N", None, "N"),
    Hotkey("undo", "Undo the last edit (saved as a new revision)", "Z", "cmd/ctrl", "Ctrl+Z"),
    *(
        Hotkey(
            "show_camera",
            f"Show camera {i} large (again: all cameras)",
            cast(Key, str(i)),
            None,
            str(i),
            camera=i,
            listed=False,
        )
        for i in range(1, MAX_CAMERA_KEYS + 1)
    ),
    Hotkey("show_camera", "Show all cameras", "0", None, "0", camera=0),
    Hotkey("help", "Show / hide this list of keys", "?", None, "?"),
    Hotkey("help", "Show / hide this list of keys", "?", "shift", "?", listed=False),
    Hotkey("close_help", "Close the list of keys", "escape", None, "Esc"),
)
#: What the key table shows for the digit keys (one row, not nine).
CAMERA_ROW = ("1 … 9", "Show camera N large (the same key again: all cameras)")


def slider_at(t_ns: int, start_ns: int) -> float:
    """The first slider position (s, 0.01 s grid) at or after time `t_ns`."""
    return -(-max(0, t_ns - start_ns) // GRID_NS) * GRID_NS / 1e9


def frame_step(
    times_ns: np.ndarray, t_ns: int, start_ns: int, direction: Literal[-1, 1]
) -> float | None:
    """Slider position of the frame after (1) or before (-1) the one shown at `t_ns`
    (`times_ns`: (N,) int64 sorted frame log times, ns); None at either end."""
    shown = int(np.searchsorted(times_ns, t_ns, side="right")) - 1
    j = shown + direction
    if direction < 0 and shown < 0:
        return None
    if j < 0 or j >= len(times_ns):
        return None
    return slider_at(int(times_ns[j]), start_ns)


def keyframe_step(
    keyframes_ns: Sequence[int], slider_s: float, start_ns: int, direction: Literal[-1, 1]
) -> float | None:
    """Slider position of the nearest keyframe strictly after (1) or before (-1) the slider
    position `slider_s`; None when there is none that way."""
    positions = sorted(slider_at(t, start_ns) for t in keyframes_ns)
    eps = GRID_NS / 2e9
    if direction > 0:
        return next((p for p in positions if p > slider_s + eps), None)
    return next((p for p in reversed(positions) if p < slider_s - eps), None)


def help_html() -> str:
    """The key table shown in the page and in the `?` overlay."""
    listed = [(h.shown, h.label) for h in HOTKEYS if h.listed]
    at = next(i for i, (shown, _) in enumerate(listed) if shown == "0")
    listed.insert(at, CAMERA_ROW)
    rows = "".join(f"<tr><td><kbd>{k}</kbd></td><td>{html.escape(t)}</td></tr>" for k, t in listed)
    return (
        f'<table data-hotkeys style="font: 12px sans-serif; border-spacing: 8px 2px">{rows}</table>'
    )
