"""Appearance options of the sim scenes: what the cameras show, never what happens.

The paper's fixed_password shuffles nine digit caps per episode, and at the 32 px frames a
2-core CPU trains on, a cap is about 2 px in the top view: a policy cannot read the glyph,
so the task stops at perception before memory is tested. These options change only pixels
and cameras; the physics, the expert's draws, the presses and the success of every seed
are the same with and without them (tests/sim/test_appearance.py):

- `colour_caps`: each digit's cap is painted its own colour (the glyph kept on it), so the
  digit is legible from a few pixels. Digits 1-4 (the fixed password's) get the four most
  separable colours.
- `keypad_camera`: a fixed camera above the keypad (`/cam_keypad/image/compressed`), framed
  on the 3x3 grid, so at 64 px each cap spans ~12 px. The arm can cover it while pressing,
  as a real fixed camera's view can be covered.

`bpp-sim record --appearance colour_caps,keypad_camera` records with them; the episode
metadata's `appearance` names them ("" for none), and `bpp-eval` builds its scenes from the
run's recorded demos the same way. Both apply to the password tasks only.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

from data_schemas.errors import BppError

#: Camera name in the model -> image topic in recorded episodes.
KEYPAD_CAMERA = "keypad"
KEYPAD_TOPIC = "/cam_keypad/image/compressed"
#: The tasks each option applies to.
APPLIES = {
    "colour_caps": ("fixed_password", "variable_password", "fixed_password_layout"),
    "keypad_camera": ("fixed_password", "variable_password", "fixed_password_layout"),
}
#: Cap colour per digit (RGB), and its glyph's colour. 1-4: red, green, blue, yellow.
CAP_COLOURS = {
    "1": (220, 30, 30),
    "2": (30, 160, 50),
    "3": (35, 70, 225),
    "4": (240, 215, 30),
    "5": (30, 30, 30),
    "6": (245, 245, 245),
    "7": (200, 50, 200),
    "8": (40, 200, 210),
    "9": (240, 130, 25),
}


class AppearanceError(BppError):
    """An unknown appearance option, or one the task has no use for."""


@dataclass(frozen=True)
class Appearance:
    """Which options are on (all off: the paper's scenes)."""

    colour_caps: bool = False
    keypad_camera: bool = False

    @classmethod
    def parse(cls, text: str, task: str | None = None) -> Appearance:
        """`text`: comma-separated option names ("" or "none": none). With `task`, refuse
        options that do not apply to it. Raises AppearanceError naming the known ones."""
        names = [n.strip() for n in text.split(",") if n.strip() and n.strip() != "none"]
        known = [f.name for f in fields(cls)]
        for n in names:
            if n not in known:
                raise AppearanceError(f"unknown appearance option {n!r}; known: {', '.join(known)}")
        out = cls(**{n: True for n in names})
        if task is not None:
            out.check(task)
        return out

    def check(self, task: str) -> None:
        """Raise AppearanceError for an option that does not apply to `task`."""
        for n in self.text().split(","):
            if n and task not in APPLIES[n]:
                raise AppearanceError(
                    f"appearance option {n} applies to {', '.join(APPLIES[n])}, not {task}"
                )

    def text(self) -> str:
        """The options on, comma-separated, in declaration order ("" for none)."""
        return ",".join(f.name for f in fields(self) if getattr(self, f.name))


def glyph_colour(digit: str) -> tuple[int, int, int]:
    """Black on light caps, white on dark ones (by the cap's luma)."""
    r, g, b = CAP_COLOURS[digit]
    return (15, 15, 15) if 0.299 * r + 0.587 * g + 0.114 * b > 110 else (240, 240, 240)
