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


#: Speed of hover_script's rise and drift, m/s.
HOVER_SPEED = 0.25


def hover_script(
    start_cmd: np.ndarray,
    hold_s: float,
    hover_z: float,
    drift_xy: tuple[float, float] | np.ndarray | None = None,
) -> Iterator[np.ndarray]:
    """Hold the hand still for `hold_s` s at height `hover_z` m or above, then stop.

    `start_cmd`: `(4,)` `[x, y, z, finger]` m, the command to start from; the hand first rises
    to `hover_z` if it is lower. With `drift_xy` ((2,) m) it drifts there at that height,
    lingers, and comes back above where it started. Yields `max(round(hold_s / DT), moves)`
    `(4,) float64` actions, one per control step; the fingers keep `start_cmd`'s opening.
    Open-loop: the shifted evaluation's freeze (`trainer.evaluation.shifts`)."""
    start = np.asarray(start_cmd, np.float64).copy()
    above = (float(start[0]), float(start[1]), max(float(start[2]), hover_z))
    m = Motion(start)
    out = list(m.move(above, HOVER_SPEED, min_s=0.1)) if start[2] < hover_z else []
    total = max(1, round(hold_s / DT))
    if drift_xy is not None:
        go = list(m.move((float(drift_xy[0]), float(drift_xy[1]), above[2]), HOVER_SPEED))
        back = list(Motion(go[-1]).move(above, HOVER_SPEED))
        linger = max(0, (total - len(out) - len(go) - len(back)) // 2)
        out += go + [go[-1].copy() for _ in range(linger)] + back
    last = out[-1] if out else start
    out += [last.copy() for _ in range(total - len(out))]
    return iter(out)
