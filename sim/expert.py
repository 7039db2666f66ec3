"""Motion primitives for the scripted experts: smooth point-to-point moves, holds and grips.

A primitive is a generator of `(4,)` actions `[x, y, z, finger]`, one per 20 ms control step,
starting from the last command; experts chain them with `yield from`.
"""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np

import sim.robot as robot

DT = 0.02


class Motion:
    """The expert's commanded target and the primitives that move it."""

    def __init__(self, start: np.ndarray) -> None:
        self.cmd = np.asarray(start, dtype=np.float64).copy()

    def move(
        self, xyz: tuple[float, float, float] | np.ndarray, speed: float, min_s: float = 0.2
    ) -> Iterator[np.ndarray]:
        """Move the hand to `xyz` (m) at about `speed` (m/s) along a minimum-jerk profile."""
        start = self.cmd[:3].copy()
        goal = np.asarray(xyz, dtype=np.float64)
        dur = max(float(np.linalg.norm(goal - start)) / speed, min_s)
        n = max(1, round(dur / DT))
        for i in range(1, n + 1):
            s = i / n
            s = 10 * s**3 - 15 * s**4 + 6 * s**5
            self.cmd[:3] = start + s * (goal - start)
            yield self.cmd.copy()

    def path(self, points: list[tuple[float, float, float]], speed: float) -> Iterator[np.ndarray]:
        for p in points:
            yield from self.move(p, speed)

    def hold(self, seconds: float) -> Iterator[np.ndarray]:
        for _ in range(max(1, round(seconds / DT))):
            yield self.cmd.copy()

    def grip(self, finger: float, seconds: float = 0.35) -> Iterator[np.ndarray]:
        """Command the finger offset (m) and wait `seconds` for the fingers to get there."""
        self.cmd[3] = finger
        yield from self.hold(seconds)

    def open(self, seconds: float = 0.35) -> Iterator[np.ndarray]:
        yield from self.grip(robot.FINGER_OPEN, seconds)

    def close(self, seconds: float = 0.4) -> Iterator[np.ndarray]:
        yield from self.grip(robot.FINGER_CLOSED, seconds)
