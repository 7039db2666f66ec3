"""Press-able buttons: a housing on the table and a spring-loaded plunger on a slide joint.

Plunger tops carry a texture (a digit drawn with OpenCV, or a plain colour). A button is
"down" when its plunger is pushed past `PRESSED_DEPTH`; `PressCounter` turns the down state
into presses (rising edges).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

from sim.appearance import CAP_COLOURS, glyph_colour
from sim.scene import png
from sim.tasks.base import joint_qpos

#: Plunger travel and the depth that counts as pressed, m.
TRAVEL = 0.010
PRESSED_DEPTH = 0.006
#: Height of a plunger's top above the table when released, m.
TOP_Z = 0.032
HALF = 0.028


def digit_texture(
    digit: str,
    size: int = 96,
    cap: tuple[int, int, int] = (245, 245, 245),
    ink: tuple[int, int, int] = (20, 20, 20),
) -> np.ndarray:
    """A key cap of colour `cap` with a bold `digit` in `ink` (default: white cap, black
    digit), (size, size, 3) uint8 RGB."""
    img = np.empty((size, size, 3), np.uint8)
    img[:] = cap
    cv2.rectangle(img, (3, 3), (size - 4, size - 4), (60, 60, 60), 3)
    font = cv2.FONT_HERSHEY_DUPLEX
    scale, thick = size / 36, max(2, size // 14)
    (w, h), _ = cv2.getTextSize(digit, font, scale, thick)
    cv2.putText(
        img,
        digit,
        ((size - w) // 2, (size + h) // 2),
        font,
        scale,
        ink,
        thick,
        cv2.LINE_AA,
    )
    return img


def button_assets(labels: dict[str, str], colour: bool = False) -> tuple[str, dict[str, bytes]]:
    """`<asset>` XML and PNG files for key caps; `labels` maps material name -> digit.
    `colour`: each digit's cap in its own colour (`sim.appearance.CAP_COLOURS`)."""
    xml, files = ['<material name="housing" rgba="0.2 0.21 0.23 1"/>'], {}
    for mat, digit in labels.items():
        if colour:
            tex = digit_texture(digit, cap=CAP_COLOURS[digit], ink=glyph_colour(digit))
        else:
            tex = digit_texture(digit)
        files[f"{mat}.png"] = png(tex)
        xml.append(
            f'<texture name="{mat}" type="cube" file="{mat}.png"/>'
            f'<material name="{mat}" texture="{mat}" specular="0.1"/>'
        )
    return "".join(xml), files


def button_xml(name: str, x: float, y: float, material: str, half: float = HALF) -> str:
    """One button centred at (x, y) on the table top; the plunger joint is `{name}_joint`."""
    h = half + 0.008
    return f"""
    <body name="{name}" pos="{x:.4f} {y:.4f} 0">
      <geom type="box" size="{h:.4f} {h:.4f} 0.006" pos="0 0 0.006" material="housing"
            contype="0" conaffinity="0"/>
      <body name="{name}_plunger" pos="0 0 {TOP_Z - 0.007:.4f}">
        <joint name="{name}_joint" type="slide" axis="0 0 1" range="{-TRAVEL} 0"
               stiffness="400" damping="8" springref="0.004" armature="0.2"/>
        <geom type="box" size="{half:.4f} {half:.4f} 0.007" material="{material}" mass="0.1"
              solref="0.004 1"/>
      </body>
    </body>"""


@dataclass
class PressCounter:
    """Tracks which buttons are down and the sequence of presses (by button label)."""

    names: tuple[str, ...]
    labels: tuple[str, ...]
    pressed: list[str] = field(default_factory=list)
    down: int | None = None

    def bind(self, model: mujoco.MjModel) -> None:
        self._adr = [joint_qpos(model, f"{n}_joint") for n in self.names]
        self.pressed.clear()
        self.down = None

    def update(self, data: mujoco.MjData) -> bool:
        """Register a press on a rising edge; returns True if a new press began."""
        depths = [-float(data.qpos[a]) for a in self._adr]
        now = next((i for i, d in enumerate(depths) if d > PRESSED_DEPTH), None)
        # Release needs the plunger back past half the threshold (hysteresis against jitter).
        if self.down is not None and depths[self.down] > PRESSED_DEPTH / 2:
            return False
        began = now is not None and self.down is None
        self.down = now
        if began and now is not None:
            self.pressed.append(self.labels[now])
        return began

    @property
    def is_down(self) -> bool:
        return self.down is not None


def press_motion_z() -> tuple[float, float]:
    """Fingertip heights for pressing: (hover above the cap, pushed down), m."""
    return TOP_Z + 0.035, TOP_Z - TRAVEL - 0.006
