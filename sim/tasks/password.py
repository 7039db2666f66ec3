"""Shared logic of the two password tasks: press a sequence of labelled buttons.

The signal `button_pressed` is True while any button is down; each press is one keyframe.
The episode ends once the `len(target)`-th press is released. Score is
`(n - Hamming(entered, target)) / n`; presses missing at the end count as wrong.

The scripted expert presses the digits in an operator style (`sim.styles`). Two scripts serve
the shifted evaluation: `press_script` lets a style enter some of the digits from wherever
the hand is and then hands back; `freeze_script` hovers, optionally over a wrong button,
without pressing anything.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

import sim.robot as robot
import sim.tasks.buttons as buttons
from sim.appearance import KEYPAD_CAMERA, Appearance
from sim.expert import DT, Motion, hover_script
from sim.scene import SceneParts, look_at
from sim.styles import StyleSpec, chance, draw, get_style
from sim.tasks.base import one_hot

#: The keypad camera's vertical field of view, degrees.
KEYPAD_FOVY = 45
#: Its angle below the horizontal, degrees.
KEYPAD_ELEVATION = 40


def hamming_score(entered: list[str], target: str) -> float:
    """`(n - Hamming(entered[:n], target)) / n`; missing presses count as wrong."""
    n = len(target)
    return sum(a == b for a, b in zip(entered[:n], target, strict=False)) / n


def _keypad_camera(cx: float, cy: float, half_x: float, half_y: float) -> str:
    """A fixed camera in front of the keypad, to the right and above, framed on its panel
    (half extents `half_x`, `half_y`, m): oblique, so the hand covers less of it than from
    straight above, where the gantry carriage is."""
    target = (cx, cy, 0.03)
    dist = 1.4 * max(half_x, half_y) / math.tan(math.radians(KEYPAD_FOVY / 2))
    # 40 degrees down, from 30 degrees right of the front: under the hand hovering above
    # the keypad rather than behind it.
    down, side = math.radians(KEYPAD_ELEVATION), math.radians(30)
    flat = dist * math.cos(down)
    pos = (cx + flat * math.sin(side), cy - flat * math.cos(side), 0.03 + dist * math.sin(down))
    return (
        f'<camera name="{KEYPAD_CAMERA}" pos="{pos[0]:.4f} {pos[1]:.4f} {pos[2]:.4f}" '
        f'xyaxes="{look_at(pos, target)}" fovy="{KEYPAD_FOVY}"/>'
    )


class PasswordEpisode:
    """Buttons with `labels` at `positions` ((N, 2) m); enter `target` (a digit string)."""

    def __init__(
        self,
        labels: list[str],
        positions: np.ndarray,
        target: str,
        task_vector: np.ndarray,
        horizon_s: float = math.inf,
    ) -> None:
        self.labels = labels
        #: The time limit the expert's operator is told, s (the task's horizon).
        self.horizon_s = horizon_s
        self.positions = positions
        self.target = target
        self.task_vector = task_vector.astype(np.float32)
        self.names = tuple(f"button{i}" for i in range(len(labels)))
        self.counter = buttons.PressCounter(self.names, tuple(labels))
        self.score = 0.0
        self.success = False
        self.done = False

    def parts(self, appearance: Appearance = Appearance()) -> SceneParts:
        mats = {f"cap_{lab}": lab for lab in sorted(set(self.labels))}
        assets, files = buttons.button_assets(mats, colour=appearance.colour_caps)
        world = "".join(
            buttons.button_xml(n, float(p[0]), float(p[1]), f"cap_{lab}")
            for n, p, lab in zip(self.names, self.positions, self.labels, strict=True)
        )
        panel_x = float(np.ptp(self.positions[:, 0])) / 2 + 0.07
        panel_y = float(np.ptp(self.positions[:, 1])) / 2 + 0.07
        cx, cy = self.positions.mean(axis=0)
        world = (
            f'<geom type="box" size="{panel_x:.3f} {panel_y:.3f} 0.002" '
            f'pos="{cx:.3f} {cy:.3f} 0.002" rgba="0.55 0.6 0.68 1"/>'
        ) + world
        if appearance.keypad_camera:
            world += _keypad_camera(float(cx), float(cy), panel_x, panel_y)
        return SceneParts(assets_xml=assets, world_xml=world, files=files)

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.counter.bind(model)

    def after_step(self, data: mujoco.MjData, action: np.ndarray, t_s: float) -> None:
        self.counter.update(data)
        n = len(self.target)
        self.score = hamming_score(self.counter.pressed, self.target)
        self.success = self.score == 1.0
        if len(self.counter.pressed) >= n and not self.counter.is_down:
            self.done = True

    def signals(self) -> dict[str, bool]:
        return {"button_pressed": self.counter.is_down}

    def oracle(self) -> np.ndarray:
        return one_hot(len(self.counter.pressed), len(self.target))

    # -- the shifted evaluation's scripts (`sim.tasks.base.Shiftable`); steps: the presses
    @property
    def n_steps(self) -> int:
        return len(self.target)

    def steps_done(self) -> int:
        return len(self.counter.pressed)

    def at_rest(self, data: mujoco.MjData) -> bool:
        del data
        return not self.counter.is_down

    def step_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        style: str,
        start: int,
        end: int,
        start_cmd: np.ndarray | None = None,
    ) -> Iterator[np.ndarray]:
        return press_script(self, data, rng, style, start, end, start_cmd)

    def freeze_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        start_cmd: np.ndarray,
        hold_s: float,
        drift: bool,
    ) -> Iterator[np.ndarray]:
        return freeze_script(self, data, rng, start_cmd, hold_s, drift)

    def expert(
        self, data: mujoco.MjData, rng: np.random.Generator, style: str = "steady"
    ) -> Iterator[np.ndarray]:
        """Press the target digits in order in operator `style` (`sim.styles.STYLES`), with
        varying speed, aim, dwell and pauses; `steady` is the original script."""
        s = get_style(style)
        m = Motion(robot.HOME)
        yield from m.close(draw(rng, s.start_s))
        op = _Operator(s, speed=draw(rng, s.speed))
        for k in range(len(self.target)):
            yield from self._press(m, data, rng, op, k)
        yield from m.move((m.cmd[0], m.cmd[1], op.hover + 0.08), op.speed)
        yield from m.hold(1.0)

    def _press(
        self, m: Motion, data: mujoco.MjData, rng: np.random.Generator, op: _Operator, k: int
    ) -> Iterator[np.ndarray]:
        """Go to target digit `k`'s button, press it, release it and wait above it.

        The operator knows the time limit: an aborted approach or an idle pause is skipped
        (its random draws still made) when it would leave less than the style's `reserve_s`
        for each press still to come; `data.time` is the episode clock, s."""
        s, hover, down = op.style, op.hover, buttons.press_motion_z()[1]
        i = self.labels.index(self.target[k])
        aim = self.positions[i] + rng.normal(0.0, s.aim_sd, 2)
        high = hover + (0.0 if op.prev == i else draw(rng, s.lift))
        if op.prev != i:
            yield from m.move((m.cmd[0], m.cmd[1], high), op.speed * draw(rng, s.rise_pace))
            if chance(rng, s.abort_p):
                feint = Motion(m.cmd)
                j = self.wrong_button(rng, i, m.cmd[:2])
                steps = list(self._feint(feint, rng, op, j, high))
                if self._can_spare(data, s, len(steps) * DT, len(self.target) - k):
                    m.cmd = feint.cmd
                    yield from steps
        yield from m.move((aim[0], aim[1], high), op.speed * draw(rng, s.segment))
        if chance(rng, s.hesitate_p):
            yield from m.hold(draw(rng, s.hesitate_s))  # hesitates before pressing
        yield from m.move((aim[0], aim[1], down), draw(rng, s.press_speed))
        yield from m.hold(draw(rng, s.hold_s))
        yield from m.move((aim[0], aim[1], hover), draw(rng, s.release_speed))
        yield from m.hold(draw(rng, s.dwell_s))
        if chance(rng, s.pause_p):
            pause = draw(rng, s.pause_s)
            if self._can_spare(data, s, pause, len(self.target) - k - 1):
                yield from m.hold(pause)
        op.prev = i

    def _can_spare(self, data: mujoco.MjData, s: StyleSpec, extra_s: float, left: int) -> bool:
        """Whether `extra_s` s now still leaves `s.reserve_s` for each of `left` presses."""
        return data.time + extra_s + left * s.reserve_s <= self.horizon_s

    def _feint(
        self, m: Motion, rng: np.random.Generator, op: _Operator, j: int, high: float
    ) -> Iterator[np.ndarray]:
        """An aborted approach: over button `j` at `high`, down to hover height, wait, up."""
        x, y = self.positions[j] + rng.normal(0.0, op.style.aim_sd, 2)
        yield from m.move((x, y, high), op.speed * draw(rng, op.style.segment))
        yield from m.move((x, y, op.hover), draw(rng, op.style.release_speed), min_s=0.1)
        yield from m.hold(draw(rng, op.style.abort_s))
        yield from m.move((x, y, high), draw(rng, op.style.release_speed), min_s=0.1)

    def wrong_button(self, rng: np.random.Generator, target: int, near: np.ndarray) -> int:
        """A button whose label is not button `target`'s, one of the three nearest to it,
        and not the one under `near` ((2,) m) where another will do."""
        wrong = [j for j, lab in enumerate(self.labels) if lab != self.labels[target]]
        far = [j for j in wrong if np.linalg.norm(self.positions[j] - near) > buttons.HALF]
        pool = far or wrong
        d = [float(np.linalg.norm(self.positions[j] - self.positions[target])) for j in pool]
        nearest = [pool[n] for n in np.argsort(d, kind="stable")[:3]]
        return int(nearest[int(rng.integers(len(nearest)))])


@dataclass
class _Operator:
    """A scripted operator's state across presses: its style, pace and memory."""

    style: StyleSpec
    #: The episode's travel pace, m/s.
    speed: float
    #: Index of the button pressed last (None before the first press).
    prev: int | None = None

    @property
    def hover(self) -> float:
        """Fingertip height while hovering over a key cap, m."""
        return buttons.TOP_Z + self.style.hover_above


def press_script(
    episode: PasswordEpisode,
    data: mujoco.MjData,
    rng: np.random.Generator,
    style: str,
    start_press: int,
    end_press: int,
    start_cmd: np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Press target digits `start_press .. end_press - 1` in operator `style`, then stop.

    Starts from the current command (`start_cmd`, `(4,)` `[x, y, z, finger]` m; default
    `data.ctrl[:4]`, the last action applied), rises to the style's travel height, and
    closes the fingers first if they are open. Yields `(4,) float64` actions, one per 20 ms
    control step, and returns once the last press is released and its dwell (and any pause)
    is over, hovering over that button, so an evaluator can hand over to a policy. It assumes
    `start_press` digits were entered already; it does not check the counter.
    """
    n = len(episode.target)
    if not 0 <= start_press <= end_press <= n:
        raise ValueError(f"press_script needs 0 <= start_press <= end_press <= {n}")
    s = get_style(style)
    start = np.asarray(data.ctrl[:4] if start_cmd is None else start_cmd, np.float64)

    def script() -> Iterator[np.ndarray]:
        if start_press == end_press:
            return
        m = Motion(start)
        if m.cmd[3] != robot.FINGER_CLOSED:
            yield from m.close(draw(rng, s.start_s))
        op = _Operator(s, speed=draw(rng, s.speed))
        for k in range(start_press, end_press):
            yield from episode._press(m, data, rng, op, k)

    return script()


def freeze_script(
    episode: PasswordEpisode,
    data: mujoco.MjData,
    rng: np.random.Generator,
    start_cmd: np.ndarray,
    hold_s: float,
    drift_to_wrong: bool,
) -> Iterator[np.ndarray]:
    """Hover without pressing anything for `hold_s` s, then stop.

    `start_cmd`: `(4,)` `[x, y, z, finger]` m, the command to start from. The hand rises to
    at least the steady hover height (`buttons.press_motion_z()[0]`, well clear of every cap)
    and stays there; with `drift_to_wrong` it drifts at that height over a wrong button (one
    whose label is not the next target digit), lingers, and comes back above where it
    started. Yields `max(round(hold_s / 0.02), moves)` `(4,) float64` actions, one per 20 ms
    control step, all at hover height or above; the fingers keep `start_cmd`'s opening.
    `data` is not read (the script is open-loop) and is taken for the scripts' common
    signature.
    """
    del data
    hover = buttons.press_motion_z()[0]
    start = np.asarray(start_cmd, np.float64)
    drift: np.ndarray | None = None
    if drift_to_wrong:
        k = len(episode.counter.pressed)
        nxt = episode.target[k] if k < len(episode.target) else None
        wrong = [j for j, lab in enumerate(episode.labels) if lab != nxt]
        away = [j for j in wrong if np.linalg.norm(episode.positions[j] - start[:2]) > buttons.HALF]
        pool = away or wrong
        drift = episode.positions[pool[int(rng.integers(len(pool)))]]
    return hover_script(start, hold_s, hover, drift)
