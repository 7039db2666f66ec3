"""Shared logic of the two password tasks: press a sequence of labelled buttons.

The signal `button_pressed` is True while any button is down; each press is one keyframe.
The episode ends once the `len(target)`-th press is released. Score is
`(n - Hamming(entered, target)) / n`; presses missing at the end count as wrong.
"""

from __future__ import annotations

from collections.abc import Iterator

import mujoco
import numpy as np

import sim.robot as robot
import sim.tasks.buttons as buttons
from sim.expert import Motion
from sim.scene import SceneParts
from sim.tasks.base import one_hot


def hamming_score(entered: list[str], target: str) -> float:
    """`(n - Hamming(entered[:n], target)) / n`; missing presses count as wrong."""
    n = len(target)
    return sum(a == b for a, b in zip(entered[:n], target, strict=False)) / n


class PasswordEpisode:
    """Buttons with `labels` at `positions` ((N, 2) m); enter `target` (a digit string)."""

    def __init__(
        self, labels: list[str], positions: np.ndarray, target: str, task_vector: np.ndarray
    ) -> None:
        self.labels = labels
        self.positions = positions
        self.target = target
        self.task_vector = task_vector.astype(np.float32)
        self.names = tuple(f"button{i}" for i in range(len(labels)))
        self.counter = buttons.PressCounter(self.names, tuple(labels))
        self.score = 0.0
        self.success = False
        self.done = False

    def parts(self) -> SceneParts:
        mats = {f"cap_{lab}": lab for lab in sorted(set(self.labels))}
        assets, files = buttons.button_assets(mats)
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

    def expert(self, data: mujoco.MjData, rng: np.random.Generator) -> Iterator[np.ndarray]:
        """Press the target digits in order, with varying speed, aim, dwell and pauses."""
        m = Motion(robot.HOME)
        hover, down = buttons.press_motion_z()
        yield from m.close(rng.uniform(0.3, 0.6))
        speed = rng.uniform(0.25, 0.45)  # this demonstrator's pace
        prev = None
        for digit in self.target:
            i = self.labels.index(digit)
            aim = self.positions[i] + rng.normal(0.0, 0.004, 2)
            high = hover + (0.0 if prev == i else rng.uniform(0.02, 0.06))
            if prev != i:
                yield from m.move((m.cmd[0], m.cmd[1], high), speed)
            yield from m.move((aim[0], aim[1], high), speed * rng.uniform(0.8, 1.2))
            if rng.random() < 0.2:
                yield from m.hold(rng.uniform(0.2, 0.6))  # hesitates before pressing
            yield from m.move((aim[0], aim[1], down), rng.uniform(0.12, 0.2))
            # Held down well over one 2 Hz query period, so every press is seen once.
            yield from m.hold(rng.uniform(0.8, 1.1))
            yield from m.move((aim[0], aim[1], hover), rng.uniform(0.12, 0.2))
            yield from m.hold(rng.uniform(0.55, 0.8))
            prev = i
        yield from m.move((m.cmd[0], m.cmd[1], hover + 0.08), speed)
        yield from m.hold(1.0)
