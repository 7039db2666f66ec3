"""The shared scene around every task: room, table, lights, the fixed top camera, the robot.

`compose()` wraps a task's MJCF pieces into one model document. Rendering is kept cheap on
CPUs, where shadow maps are the largest part of a frame's render time: no light casts
shadows and `offsamples=0` (`benchmarks/sim_record.py` measures the render time per task).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import mujoco
import numpy as np

import sim.robot as robot

#: Physics step, s. 10 physics steps per 50 Hz control step.
TIMESTEP = 0.002
#: Table top half extents, m (the top surface is z = 0).
TABLE_HALF = (0.55, 0.45)


@dataclass(frozen=True)
class SceneParts:
    """A task's contribution to the model: MJCF fragments and in-memory asset files.

    `assets` maps file names used in `<texture file=...>` to PNG bytes.
    """

    assets_xml: str = ""
    world_xml: str = ""
    equality_xml: str = ""
    contact_xml: str = ""
    files: dict[str, bytes] = field(default_factory=dict)


def look_at(pos: tuple[float, float, float], target: tuple[float, float, float]) -> str:
    """MJCF `xyaxes` for a camera at `pos` looking at `target` with world +z up."""
    p, t = np.asarray(pos, float), np.asarray(target, float)
    fwd = (t - p) / np.linalg.norm(t - p)
    x = np.cross(fwd, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, fwd)
    return " ".join(f"{v:.4f}" for v in (*x, *y))


def png(img_rgb: np.ndarray) -> bytes:
    """PNG bytes of an `(H, W, 3) uint8` RGB image (for in-memory textures)."""
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img_rgb, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


def _wood_texture(seed: int = 3) -> np.ndarray:
    """A light wood-grain table texture, (256, 256, 3) uint8, generated with OpenCV."""
    rng = np.random.default_rng(seed)
    h = w = 256
    noise = rng.normal(0, 1, (h, 8)).astype(np.float32)
    grain = cv2.resize(noise, (w, h), interpolation=cv2.INTER_CUBIC)
    grain = cv2.GaussianBlur(grain, (0, 0), 3)
    ys = np.linspace(0, 30, h)[:, None] + 2.0 * grain
    v = 0.5 + 0.5 * np.sin(ys + 0.3 * np.sin(np.linspace(0, 6, w))[None, :])
    base = np.array([196, 160, 118], np.float32)
    dark = np.array([160, 120, 82], np.float32)
    img = base[None, None, :] * (1 - 0.35 * v[..., None]) + dark * 0.35 * v[..., None]
    return np.clip(img, 0, 255).astype(np.uint8)


def compose(parts: SceneParts) -> tuple[str, dict[str, bytes]]:
    """The full MJCF document and its asset files for a task's `parts`."""
    tx, ty = TABLE_HALF
    top_cam = look_at((0.0, -0.9, 0.95), (0.0, 0.06, 0.04))
    files = {"table_wood.png": png(_wood_texture()), **parts.files}
    xml = f"""
<mujoco model="bpp_scene">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{TIMESTEP}" integrator="implicitfast" cone="elliptic" impratio="5"/>
  <visual>
    <global offwidth="512" offheight="512"/>
    <quality shadowsize="0" offsamples="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.35 0.35 0.35" specular="0.1 0.1 0.1"/>
    <map znear="0.002"/>
  </visual>
  <asset>
    <texture name="floor" type="2d" builtin="checker" rgb1="0.42 0.44 0.48"
             rgb2="0.36 0.38 0.42" width="256" height="256"/>
    <material name="floor" texture="floor" texrepeat="6 6"/>
    <texture name="wall" type="2d" builtin="flat" rgb1="0.78 0.80 0.83" width="16" height="16"/>
    <material name="wall" texture="wall"/>
    <texture name="table_wood" type="2d" file="table_wood.png"/>
    <material name="table" texture="table_wood" texrepeat="2 2" specular="0.2"/>
    <material name="table_leg" rgba="0.35 0.28 0.22 1"/>
    {robot.robot_assets()}
    {parts.assets_xml}
  </asset>
  <worldbody>
    <light name="key" pos="0.4 -0.6 1.8" dir="-0.2 0.3 -1" diffuse="0.55 0.55 0.52"
           castshadow="false"/>
    <light name="fill" pos="-0.6 0.2 1.5" dir="0.3 -0.1 -1" diffuse="0.3 0.3 0.33"
           castshadow="false"/>
    <geom name="floor" type="plane" size="3 3 0.1" pos="0 0 -0.75" material="floor"/>
    <geom name="wall" type="box" size="3 0.02 1.5" pos="0 1.2 0.5" material="wall"
          contype="0" conaffinity="0"/>
    <camera name="top" pos="0 -0.9 0.95" xyaxes="{top_cam}" fovy="45"/>
    <body name="table">
      <geom name="table_top" type="box" size="{tx} {ty} 0.02" pos="0 0 -0.02" material="table"
            friction="1 0.01 0.001"/>
      {
        "".join(
            f'<geom type="box" size="0.03 0.03 0.365" pos="{sx * (tx - 0.05)} '
            f'{sy * (ty - 0.05)} -0.405" material="table_leg"/>'
            for sx in (-1, 1)
            for sy in (-1, 1)
        )
    }
    </body>
    {robot.robot_body()}
    {parts.world_xml}
  </worldbody>
  {robot.robot_actuators()}
  {parts.equality_xml}
  {parts.contact_xml}
</mujoco>
"""
    return xml, files


def build_model(parts: SceneParts) -> mujoco.MjModel:
    """Compile a task's scene into a model (raises mujoco's ValueError on bad MJCF)."""
    xml, files = compose(parts)
    return mujoco.MjModel.from_xml_string(xml, assets=files)
