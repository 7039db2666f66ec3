"""ingredient_insertion: put exactly two lemons in the red bowl, then press the button.

6-10 lemons lie at random on the table. A lemon that touches the bowl vanishes (alpha 0, no
collisions, parked under the table), so the policy cannot count lemons in the bowl and must
remember how many it inserted. Success iff exactly two lemons went in and then the button was
pressed; the episode ends when the button is released.

Signal `lemon_released`: True from the moment the gripper lets go of a lemon above the bowl
until the hand closes again or leaves the bowl (the expert lingers 1.5-2 s so a 1 Hz query
sees it). Oracle: one-hot of lemons in the bowl (3 classes, 0..2).

`ingredient_insertion_easy` is a variant, not the paper's task, for the compute a CPU trains
with: the same rules, 6-10 lemons and the vanishing, but each lemon 1.5x as long and 1.25x as
high (the same width across the fingers, so they still close on it), grasped within 3 cm
of the pinch point (not 1.8 cm), and spawned in the middle 0.6 x 0.44 m of the table (not
0.8 x 0.54 m). At 32 px a lemon is then two to four pixels of the top camera, not one or
two, and a grasp tolerates the error of a policy that sees that little.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

import sim.robot as robot
import sim.tasks.buttons as buttons
from sim.appearance import Appearance
from sim.expert import Motion, hover_script
from sim.scene import SceneParts
from sim.styles import StyleSpec, chance, draw, get_style
from sim.tasks.base import TaskSpec, body_id, labeling_task, one_hot

BOWL_XY = (0.24, 0.14)
BOWL_R = 0.085
BUTTON_XY = (-0.3, 0.2)
LEMON_HALF = (0.019, 0.027, 0.016)
#: Height the hand travels and hovers at between lemons, m (the freeze shift holds there).
TRAVEL_Z = 0.15
#: Lemons that touched the bowl are parked here (m), out of every camera's view.
PARK = (0.0, 0.0, -2.0)


@dataclass(frozen=True)
class Variant:
    """What the easy variant changes: lemon half sizes (m; x across the fingers), the grasp
    tolerance (m, pinch point to lemon centre) and the spawn box (m, x and y ranges)."""

    lemon_half: tuple[float, float, float] = LEMON_HALF
    grasp_tolerance: float = robot.Grasper.tolerance
    spawn_x: tuple[float, float] = (-0.4, 0.4)
    spawn_y: tuple[float, float] = (-0.28, 0.26)


PAPER = Variant()
EASY = Variant(
    lemon_half=(LEMON_HALF[0], LEMON_HALF[1] * 1.5, LEMON_HALF[2] * 1.25),
    grasp_tolerance=0.03,
    spawn_x=(-0.3, 0.3),
    spawn_y=(-0.22, 0.22),
)


def lemon_positions(rng: np.random.Generator, n: int, v: Variant = PAPER) -> np.ndarray:
    """(n, 2) lemon centres in `v`'s spawn box, m, clear of the bowl, the button and each
    other."""
    out: list[np.ndarray] = []
    while len(out) < n:
        p = np.array([rng.uniform(*v.spawn_x), rng.uniform(*v.spawn_y)])
        if np.linalg.norm(p - BOWL_XY) < BOWL_R + 0.07 or np.linalg.norm(p - BUTTON_XY) < 0.1:
            continue
        if all(np.linalg.norm(p - q) > 0.085 for q in out):
            out.append(p)
    return np.array(out)


class IngredientEpisode:
    def __init__(self, rng: np.random.Generator, variant: Variant = PAPER) -> None:
        self.variant = variant
        self.n = int(rng.integers(6, 11))
        self.xy = lemon_positions(rng, self.n, variant)
        self.yaw = rng.uniform(-0.4, 0.4, self.n)
        self.lemons = tuple(f"lemon{i}" for i in range(self.n))
        #: Grasps the expert missed and retried (for tests and statistics).
        self.missed_grasps = 0
        self.grasper = robot.Grasper(self.lemons, tolerance=variant.grasp_tolerance)
        self.button = buttons.PressCounter(("button",), ("go",))
        self.task_vector = np.zeros(0, np.float32)
        self.in_bowl = [False] * self.n
        self.inserted = 0
        self.released = False
        self.pressed_with: int | None = None
        self.score = 0.0
        self.success = False
        self.done = False

    def parts(self, appearance: Appearance = Appearance()) -> SceneParts:
        del appearance  # no appearance option applies to this task (`sim.appearance`)
        lx, ly, lz = self.variant.lemon_half
        lemons = "".join(
            f'<body name="{name}" pos="{x:.4f} {y:.4f} {lz + 0.001}" euler="0 0 {yaw:.3f}">'
            f'<freejoint/><geom name="{name}" type="ellipsoid" size="{lx} {ly} {lz}" '
            f'material="lemon" mass="0.05" condim="6" friction="1.2 0.02 0.01"/></body>'
            for name, (x, y), yaw in zip(self.lemons, self.xy, self.yaw, strict=True)
        )
        bx, by = BOWL_XY
        walls = "".join(
            f'<geom name="bowl_wall{k}" type="box" size="0.006 {BOWL_R * 0.29:.4f} 0.024" '
            f'pos="{bx + BOWL_R * np.cos(a):.4f} {by + BOWL_R * np.sin(a):.4f} 0.026" '
            f'euler="0 -0.25 {a:.4f}" material="bowl"/>'
            for k, a in enumerate(np.linspace(0, 2 * np.pi, 12, endpoint=False))
        )
        bowl = (
            f'<body name="bowl"><geom name="bowl_base" type="cylinder" '
            f'size="{BOWL_R - 0.01} 0.004" pos="{bx} {by} 0.004" material="bowl"/>'
            f"{walls}</body>"
        )
        button = buttons.button_xml("button", BUTTON_XY[0], BUTTON_XY[1], "cap_red", half=0.03)
        assets = (
            '<material name="lemon" rgba="0.98 0.85 0.12 1" specular="0.4"/>'
            '<material name="bowl" rgba="0.85 0.08 0.08 1" specular="0.3"/>'
            '<material name="cap_red" rgba="0.9 0.1 0.1 1" specular="0.4"/>'
            '<material name="housing" rgba="0.2 0.21 0.23 1"/>'
        )
        return SceneParts(
            assets_xml=assets,
            world_xml=lemons + bowl + button,
            equality_xml=robot.grasp_welds(self.lemons),
        )

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model = model
        self.grasper.bind(model)
        self.button.bind(model)
        self._lemon_bodies = [body_id(model, n) for n in self.lemons]
        self._lemon_geoms = {
            int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)): i
            for i, n in enumerate(self.lemons)
        }
        bowl = body_id(model, "bowl")
        self._bowl_geoms = {g for g in range(model.ngeom) if model.geom_bodyid[g] == bowl}
        self._lemon_qpos = [
            int(model.jnt_qposadr[model.body_jntadr[b]]) for b in self._lemon_bodies
        ]

    def lemon_xyz(self, data: mujoco.MjData, i: int) -> np.ndarray:
        return data.xpos[self._lemon_bodies[i]].copy()

    def nearest_lemons(self, data: mujoco.MjData, xy: np.ndarray) -> list[int]:
        """Lemons still on the table, nearest to `xy` ((2,) m) first."""
        left = [i for i in range(self.n) if not self.in_bowl[i]]
        dist = [float(np.linalg.norm(self.lemon_xyz(data, i)[:2] - xy)) for i in left]
        return [left[k] for k in np.argsort(dist, kind="stable")]

    def over_bowl(self, data: mujoco.MjData) -> bool:
        hand = data.site_xpos[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, "pinch")]
        return bool(np.linalg.norm(hand[:2] - BOWL_XY) < BOWL_R + 0.03)

    def after_step(self, data: mujoco.MjData, action: np.ndarray, t_s: float) -> None:
        held = self.grasper.held
        self.grasper.update(data, float(action[3]), [not b for b in self.in_bowl])
        over = self.over_bowl(data)
        if held is not None and self.grasper.held is None and over:
            self.released = True
        if not over or action[3] < robot.GRIP_CLOSING:
            self.released = False
        self._vanish_touching(data)
        if self.button.update(data) and self.pressed_with is None:
            self.pressed_with = self.inserted
        if self.pressed_with is not None and not self.button.is_down:
            self.done = True
        self.success = self.pressed_with == 2
        self.score = float(self.success)

    def _vanish_touching(self, data: mujoco.MjData) -> None:
        for c in data.contact[: data.ncon]:
            g1, g2 = int(c.geom1), int(c.geom2)
            if g1 in self._bowl_geoms:
                g1, g2 = g2, g1
            i = self._lemon_geoms.get(g1)
            if i is None or g2 not in self._bowl_geoms or self.in_bowl[i]:
                continue
            self.in_bowl[i] = True
            self.inserted += 1
            g = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, self.lemons[i])
            self.model.geom_rgba[g, 3] = 0.0
            self.model.geom_contype[g] = 0
            self.model.geom_conaffinity[g] = 0
            self.model.body_gravcomp[self._lemon_bodies[i]] = 1.0
            adr = self._lemon_qpos[i]
            data.qpos[adr : adr + 3] = PARK
            data.qvel[self.model.body_dofadr[self._lemon_bodies[i]] :][:6] = 0.0

    def signals(self) -> dict[str, bool]:
        return {"lemon_released": self.released}

    def oracle(self) -> np.ndarray:
        return one_hot(self.inserted, 3)

    def expert(
        self, data: mujoco.MjData, rng: np.random.Generator, style: str = "steady"
    ) -> Iterator[np.ndarray]:
        """Pick the lemon nearest the hand, twice (some grasps miss and are retried), drop
        each in the bowl, then press the button, in operator `style` (`sim.styles.STYLES`):
        its pace scales the travel, its linger the waits; some styles hesitate before a
        grasp, `searcher` sometimes heads for the next nearest lemon first. `steady` is the
        original script.

        Nearest first, not a random lemon: which lemon comes next is then a function of
        the scene, and a policy that imitates a random pick among 6-10 lemons averages
        them and closes its gripper on the table between them (measured: oracle rollouts
        at 32 px grasped 6-17 cm from every lemon). The lemons in the bowl still vanish,
        so how many went in must still be remembered."""
        s = get_style(style)
        m = Motion(robot.HOME)
        speed = rng.uniform(0.3, 0.5) * s.pace
        yield from m.hold(rng.uniform(0.2, 0.8) * s.linger)
        for _ in range(2):
            yield from self._insert(m, data, rng, s, speed)
        yield from self._press_button(m, rng, speed)

    def _insert(
        self, m: Motion, data: mujoco.MjData, rng: np.random.Generator, s: StyleSpec, speed: float
    ) -> Iterator[np.ndarray]:
        """Pick the lemon nearest the hand (retrying missed grasps), drop it in the bowl and
        move aside."""
        near = self.nearest_lemons(data, m.cmd[:2])
        i = near[0]
        if chance(rng, s.reach_abort_p) and len(near) > 1:  # heads for another, changes its mind
            q = self.lemon_xyz(data, near[1])
            yield from m.move((q[0], q[1], 0.12), speed)
            yield from m.hold(draw(rng, s.abort_s))
        for attempt in range(4):
            p = self.lemon_xyz(data, i)
            aim = p[:2] + rng.normal(0.0, 0.003, 2)
            if attempt == 0 and rng.random() < 0.25:
                aim[1] += rng.choice([-1.0, 1.0]) * rng.uniform(0.045, 0.055)  # a miss
            yield from m.move((aim[0], aim[1], 0.12), speed * rng.uniform(0.8, 1.2))
            if chance(rng, s.reach_hesitate_p):
                yield from m.hold(draw(rng, s.reach_hesitate_s))
            yield from m.move((aim[0], aim[1], 0.004), rng.uniform(0.15, 0.25))
            yield from m.close(rng.uniform(0.35, 0.5))
            yield from m.move((aim[0], aim[1], 0.14), rng.uniform(0.15, 0.25))
            if self.grasper.held == i:
                break
            self.missed_grasps += 1
            yield from m.open(rng.uniform(0.3, 0.6))  # missed: open and try again
        yield from self._drop(m, rng, s, speed)

    def _drop(
        self, m: Motion, rng: np.random.Generator, s: StyleSpec, speed: float
    ) -> Iterator[np.ndarray]:
        """Carry whatever is held over the bowl, open, and move aside."""
        drop = np.asarray(BOWL_XY) + rng.normal(0.0, 0.01, 2)
        yield from m.move((drop[0], drop[1], 0.15), speed * rng.uniform(0.8, 1.2))
        yield from m.hold(rng.uniform(0.1, 0.4) * s.linger)
        yield from m.open(rng.uniform(1.6, 2.0))
        yield from m.move((drop[0] - 0.13, drop[1] - 0.1, 0.15), speed)

    def _press_button(
        self, m: Motion, rng: np.random.Generator, speed: float
    ) -> Iterator[np.ndarray]:
        hover, down = buttons.press_motion_z()
        bx, by = np.asarray(BUTTON_XY) + rng.normal(0.0, 0.004, 2)
        yield from m.close(0.3)
        yield from m.move((bx, by, hover + 0.04), speed)
        yield from m.move((bx, by, down), rng.uniform(0.12, 0.2))
        yield from m.hold(rng.uniform(0.5, 0.8))
        yield from m.move((bx, by, hover + 0.05), 0.2)
        yield from m.hold(1.0)

    # -- the shifted evaluation's scripts (`trainer.evaluation.shifts`); steps: the two
    # insertions, then the button press
    @property
    def n_steps(self) -> int:
        return 3

    def steps_done(self) -> int:
        """Lemons in the bowl, plus one once the button was pressed."""
        return self.inserted + (self.pressed_with is not None)

    def at_rest(self, data: mujoco.MjData) -> bool:
        """Between steps: nothing held and the hand away from the bowl and the button."""
        return self.grasper.held is None and not self.over_bowl(data) and not self.button.is_down

    def step_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        style: str,
        start: int,
        end: int,
        start_cmd: np.ndarray | None = None,
    ) -> Iterator[np.ndarray]:
        """Steps `start .. end - 1` (insertions 0 and 1, the button press 2) in operator
        `style` from the current command (`start_cmd`, default `data.ctrl[:4]`), then stop,
        aside of the bowl or above the button. It rises to travel height first, drops a
        lemon the hand holds, and opens the fingers before a grasp; it assumes `start`
        steps were done and does not check."""
        if not 0 <= start <= end <= self.n_steps:
            raise ValueError(f"step_script needs 0 <= start <= end <= {self.n_steps}")
        s = get_style(style)
        m = Motion(np.asarray(data.ctrl[:4] if start_cmd is None else start_cmd, np.float64))

        def script() -> Iterator[np.ndarray]:
            if start == end:
                return
            speed = rng.uniform(0.3, 0.5) * s.pace
            if m.cmd[2] < 0.12:
                yield from m.move((m.cmd[0], m.cmd[1], 0.12), 0.2)
            for _ in range(start, min(end, 2)):
                if self.grasper.held is not None:
                    yield from self._drop(m, rng, s, speed)
                    continue
                if m.cmd[3] < robot.FINGER_OPEN:
                    yield from m.open(0.4)
                yield from self._insert(m, data, rng, s, speed)
            if end == self.n_steps:
                yield from self._press_button(m, rng, speed)

        return script()

    def freeze_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        start_cmd: np.ndarray,
        hold_s: float,
        drift: bool,
    ) -> Iterator[np.ndarray]:
        """Hover at travel height for `hold_s` s, drifting over the bowl and back with
        `drift` (an empty hand where lemons went in: no lemon is released), then stop."""
        del data, rng
        return hover_script(start_cmd, hold_s, TRAVEL_Z, BOWL_XY if drift else None)


def make(rng: np.random.Generator) -> IngredientEpisode:
    return IngredientEpisode(rng)


def make_easy(rng: np.random.Generator) -> IngredientEpisode:
    return IngredientEpisode(rng, EASY)


SPEC = TaskSpec(
    task=labeling_task("ingredient_insertion"),
    horizon_s=40.0,
    oracle_dim=3,
    task_vector_dim=0,
    summary="drop exactly two of 6-10 lemons into the red bowl, then press the button",
    make=make,
)

#: A variant, not the paper's task (see the module docstring).
EASY_SPEC = TaskSpec(
    task=labeling_task("ingredient_insertion_easy"),
    horizon_s=40.0,
    oracle_dim=3,
    task_vector_dim=0,
    summary="ingredient_insertion with longer lemons, a 3 cm grasp and a smaller spawn area "
    "(a variant, not the paper's task)",
    make=make_easy,
)
