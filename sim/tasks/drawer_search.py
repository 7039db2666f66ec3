"""drawer_search: two cabinets x three drawers; find the key and drop it on the table centre.

The key lies in one of the six drawers. Success: the key touches the target region at the
table centre. The expert searches like the paper's demonstrator: it picks the left or right
cabinet and top-down or bottom-up at random, and if the key is not in the first cabinet it
picks the order again for the second one. It opens a drawer by hooking a finger behind the
handle bar and pulling, looks, and closes it again if the drawer is empty.

Signal `drawer_open`: any drawer open far enough to see inside (one keyframe per opened
drawer). Oracle: `(6,) float32`, 1 for each drawer opened so far (drawer = cabinet * 3 +
level; cabinet 0 is the left one, level 0 the bottom one).
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

import sim.robot as robot
from sim.appearance import Appearance
from sim.expert import Motion
from sim.scene import SceneParts
from sim.styles import StyleSpec, chance, draw, get_style
from sim.tasks.base import TaskSpec, body_id, joint_qpos, labeling_task

CABINET_X = (-0.2, 0.2)
#: y of the drawer fronts (closed), m; the cabinets extend behind it.
FRONT_Y = 0.16
#: Handle-bar height of each drawer level, m.
LEVEL_Z = (0.095, 0.21, 0.325)
CAB_HALF = (0.11, 0.12)
CAB_TOP = 0.35
DRAWER_HALF_W = 0.1
DRAWER_DEPTH = 0.22
#: How far a drawer must be open to see inside, m (and the expert's pull, m).
OPEN_SEEN = 0.08
PULL = 0.155
#: Handle standoff: the gap between drawer front and bar where a finger hooks in, m.
STANDOFF = 0.045
GAP_Y = FRONT_Y - 0.0175
TARGET_XY = (0.0, -0.12)
TARGET_R = 0.07


def _cabinet_xml(c: int, x: float) -> str:
    hx, hy = CAB_HALF
    cy = FRONT_Y + hy
    panels = [
        (f"{x - hx + 0.006:.3f} {cy:.3f} {CAB_TOP / 2:.3f}", f"0.006 {hy} {CAB_TOP / 2:.3f}"),
        (f"{x + hx - 0.006:.3f} {cy:.3f} {CAB_TOP / 2:.3f}", f"0.006 {hy} {CAB_TOP / 2:.3f}"),
        (f"{x:.3f} {cy + hy - 0.006:.3f} {CAB_TOP / 2:.3f}", f"{hx} 0.006 {CAB_TOP / 2:.3f}"),
        (f"{x:.3f} {cy:.3f} {CAB_TOP + 0.008:.3f}", f"{hx + 0.005} {hy} 0.008"),
        (f"{x:.3f} {cy:.3f} 0.004", f"{hx} {hy} 0.004"),
    ]
    panels += [(f"{x:.3f} {cy:.3f} {z - 0.094:.3f}", f"{hx} {hy} 0.004") for z in LEVEL_Z[1:]]
    geoms = "".join(
        f'<geom type="box" pos="{p}" size="{s}" material="cabinet"/>' for p, s in panels
    )
    drawers = "".join(_drawer_xml(c * 3 + k, x, z) for k, z in enumerate(LEVEL_Z))
    return f'<body name="cabinet{c}">{geoms}</body>{drawers}'


def _drawer_xml(i: int, x: float, z: float) -> str:
    w, d = DRAWER_HALF_W, DRAWER_DEPTH / 2
    return f"""
    <body name="drawer{i}" pos="{x:.3f} {FRONT_Y} {z}">
      <joint name="drawer{i}" type="slide" axis="0 1 0" range="-0.17 0" damping="6"
             frictionloss="0.4"/>
      <geom type="box" size="{w + 0.008} 0.005 0.049" pos="0 0.005 -0.037" material="drawer_front"
            mass="0.2"/>
      <geom type="box" size="{w} {d} 0.004" pos="0 {d + 0.01} -0.078" material="drawer_inside"
            mass="0.1"/>
      <geom type="box" size="0.004 {d} 0.032" pos="{-w + 0.004} {d + 0.01} -0.046"
            material="drawer_inside" mass="0.05"/>
      <geom type="box" size="0.004 {d} 0.032" pos="{w - 0.004} {d + 0.01} -0.046"
            material="drawer_inside" mass="0.05"/>
      <geom type="box" size="{w} 0.004 0.032" pos="0 {2 * d + 0.006} -0.046"
            material="drawer_inside" mass="0.05"/>
      <geom type="box" size="0.066 0.005 0.006" pos="0 {-STANDOFF + 0.005} 0" material="handle"
            mass="0.02"/>
      <geom type="box" size="0.006 {STANDOFF / 2} 0.006" pos="-0.06 {-STANDOFF / 2} 0"
            material="handle" mass="0.01"/>
      <geom type="box" size="0.006 {STANDOFF / 2} 0.006" pos="0.06 {-STANDOFF / 2} 0"
            material="handle" mass="0.01"/>
    </body>"""


class DrawerEpisode:
    def __init__(self, rng: np.random.Generator) -> None:
        self.key_drawer = int(rng.integers(6))
        self.key_offset = np.array([rng.uniform(-0.04, 0.04), rng.uniform(0.06, 0.075)])
        self.key_yaw = rng.uniform(-0.3, 0.3)
        self.task_vector = np.zeros(0, np.float32)
        #: Grasps the expert missed and retried (for tests and statistics).
        self.missed_grasps = 0
        self.grasper = robot.Grasper(("key",))
        self.checked = np.zeros(6, np.float32)
        self.any_open = False
        self.score = 0.0
        self.success = False
        self.done = False

    def parts(self, appearance: Appearance = Appearance()) -> SceneParts:
        del appearance  # no appearance option applies to this task (`sim.appearance`)
        cab = "".join(_cabinet_xml(c, x) for c, x in enumerate(CABINET_X))
        kx = CABINET_X[self.key_drawer // 3] + self.key_offset[0]
        ky = FRONT_Y + 0.01 + self.key_offset[1]
        kz = LEVEL_Z[self.key_drawer % 3] - 0.074 + 0.006
        key = f"""
        <body name="key" pos="{kx:.4f} {ky:.4f} {kz:.4f}" euler="0 0 {self.key_yaw:.3f}">
          <freejoint/>
          <geom name="key_shaft" type="box" size="0.006 0.028 0.006" material="key" mass="0.02"
                friction="1.2 0.02 0.001"/>
          <geom name="key_head" type="cylinder" size="0.017 0.005" pos="0 0.042 -0.001"
                material="key" mass="0.01"/>
          <geom type="box" size="0.008 0.004 0.004" pos="0.008 -0.02 0" material="key"
                mass="0.002"/>
        </body>"""
        tx, ty = TARGET_XY
        target = (
            f'<geom name="target" type="cylinder" size="{TARGET_R} 0.0008" '
            f'pos="{tx} {ty} 0.0008" material="target" contype="0" conaffinity="0"/>'
        )
        assets = """
        <material name="cabinet" rgba="0.93 0.93 0.9 1" specular="0.2"/>
        <material name="drawer_front" rgba="0.97 0.97 0.95 1" specular="0.3"/>
        <material name="drawer_inside" rgba="0.35 0.55 0.8 1"/>
        <material name="handle" rgba="0.2 0.2 0.22 1" specular="0.6"/>
        <material name="key" rgba="0.95 0.72 0.1 1" specular="0.8" shininess="0.8"/>
        <material name="target" rgba="0.15 0.7 0.3 1"/>
        """
        excl = "".join(f'<exclude body1="cabinet{i // 3}" body2="drawer{i}"/>' for i in range(6))
        return SceneParts(
            assets_xml=assets,
            world_xml=cab + target + key,
            equality_xml=robot.grasp_welds(("key",)),
            contact_xml=f"<contact>{excl}</contact>",
        )

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.grasper.bind(model)
        self._drawer_q = [joint_qpos(model, f"drawer{i}") for i in range(6)]
        self._key = body_id(model, "key")

    def opening(self, data: mujoco.MjData, i: int) -> float:
        """How far drawer i is pulled out, m."""
        return -float(data.qpos[self._drawer_q[i]])

    def key_xyz(self, data: mujoco.MjData) -> np.ndarray:
        return data.xpos[self._key].copy()

    def after_step(self, data: mujoco.MjData, action: np.ndarray, t_s: float) -> None:
        self.grasper.update(data, float(action[3]), [True])
        open_now = [self.opening(data, i) > OPEN_SEEN for i in range(6)]
        self.checked[np.flatnonzero(open_now)] = 1.0
        self.any_open = any(open_now)
        k = self.key_xyz(data)
        on_target = np.linalg.norm(k[:2] - TARGET_XY) < TARGET_R + 0.01 and k[2] < 0.012
        if on_target and self.grasper.held is None:
            self.success = True
            self.done = True
        self.score = float(self.success)

    def signals(self) -> dict[str, bool]:
        return {"drawer_open": self.any_open}

    def oracle(self) -> np.ndarray:
        return self.checked.copy()

    # -- the expert
    def expert(
        self, data: mujoco.MjData, rng: np.random.Generator, style: str = "steady"
    ) -> Iterator[np.ndarray]:
        """Search the cabinets in operator `style` (`sim.styles.STYLES`): its pace scales
        the travel, its linger the looks; `searcher` sometimes starts toward the other
        cabinet and turns back. `steady` is the original script."""
        s = get_style(style)
        m = Motion(robot.HOME)
        speed = rng.uniform(0.3, 0.45) * s.pace
        yield from m.close(rng.uniform(0.3, 0.7))
        first = int(rng.integers(2))
        for cab in (first, 1 - first):
            levels = [0, 1, 2] if rng.random() < 0.5 else [2, 1, 0]
            x = CABINET_X[cab] + rng.normal(0.0, 0.003)
            if chance(rng, s.reach_abort_p):  # heads for the other cabinet, turns back
                other = CABINET_X[1 - cab]
                yield from m.move((x + 0.6 * (other - x), GAP_Y - 0.06, CAB_TOP + 0.06), speed)
                yield from m.hold(draw(rng, s.abort_s))
            yield from m.move((x, GAP_Y - 0.06, CAB_TOP + 0.06), speed)
            yield from m.move((x, GAP_Y, CAB_TOP + 0.06), 0.2)
            for level in levels:
                i = cab * 3 + level
                yield from self._open(m, rng, s, x, LEVEL_Z[level])
                # Look inside: lift the fingers out of the handle so the wrist camera sees
                # over the drawer front, then hook back in unless the key is there.
                hooked = m.cmd[:3].copy()
                look = hooked + np.array([0.0, rng.uniform(0.0, 0.03), rng.uniform(0.05, 0.065)])
                yield from m.move(look, rng.uniform(0.15, 0.25))
                yield from m.hold(rng.uniform(0.4, 0.8) * s.linger)
                if i == self.key_drawer:
                    yield from self._fetch_key(m, data, rng, LEVEL_Z[level], speed)
                    return
                yield from m.move((hooked[0], hooked[1], look[2]), 0.2, min_s=0.1)
                yield from m.move(hooked, rng.uniform(0.15, 0.25))
                yield from m.move((x, GAP_Y + 0.006, m.cmd[2]), rng.uniform(0.15, 0.22))
                yield from m.hold(rng.uniform(0.5, 0.8) * s.linger)
            yield from m.move((x, GAP_Y, CAB_TOP + 0.06), 0.25 * s.pace)
            yield from m.move((x, GAP_Y - 0.06, CAB_TOP + 0.06), 0.25 * s.pace)

    def _open(
        self, m: Motion, rng: np.random.Generator, s: StyleSpec, x: float, bar_z: float
    ) -> Iterator[np.ndarray]:
        """Slide down the handle gap, hook the bar and pull the drawer out."""
        tip = bar_z - rng.uniform(0.02, 0.028)
        if chance(rng, s.reach_hesitate_p):
            yield from m.hold(draw(rng, s.reach_hesitate_s))
        yield from m.move((x, GAP_Y, m.cmd[2]), 0.1, min_s=0.1)
        yield from m.move((x, GAP_Y, tip), rng.uniform(0.2, 0.3))
        yield from m.hold(rng.uniform(0.1, 0.3))
        yield from m.move((x, GAP_Y - PULL, tip), rng.uniform(0.14, 0.22))

    def _fetch_key(
        self, m: Motion, data: mujoco.MjData, rng: np.random.Generator, bar_z: float, speed: float
    ) -> Iterator[np.ndarray]:
        clear = bar_z + 0.05
        yield from m.move((m.cmd[0], m.cmd[1], clear), 0.2)
        for attempt in range(4):
            k = self.key_xyz(data)
            aim = k[:2] + rng.normal(0.0, 0.002, 2)
            if attempt == 0 and rng.random() < 0.25:
                aim[0] += rng.choice([-1.0, 1.0]) * rng.uniform(0.05, 0.06)  # a miss
            yield from m.open(0.2)
            yield from m.move((aim[0], aim[1], clear), 0.2)
            yield from m.move((aim[0], aim[1], k[2] - 0.006), rng.uniform(0.12, 0.2))
            yield from m.close(rng.uniform(0.35, 0.5))
            yield from m.move((aim[0], aim[1], clear), 0.18)
            if self.grasper.held == 0:
                break
            self.missed_grasps += 1
        yield from m.move((m.cmd[0], m.cmd[1] - 0.06, clear), 0.2)
        tx, ty = np.asarray(TARGET_XY) + rng.normal(0.0, 0.012, 2)
        yield from m.move((tx, ty, max(clear, 0.12)), speed)
        yield from m.move((tx, ty, 0.012), 0.2)
        yield from m.open(0.5)
        yield from m.move((tx, ty, 0.15), 0.2)
        yield from m.hold(1.0)


def make(rng: np.random.Generator) -> DrawerEpisode:
    return DrawerEpisode(rng)


SPEC = TaskSpec(
    task=labeling_task("drawer_search"),
    horizon_s=50.0,
    oracle_dim=6,
    task_vector_dim=0,
    summary="search two cabinets of three drawers for a key and drop it on the table centre",
    make=make,
)
