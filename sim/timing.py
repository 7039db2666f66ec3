"""Timing statistics of demonstrations, for the shift pre-checks (benchmarks/shift_prechecks.py).

Everything works on a keyframe signal sampled at the 50 Hz control rate: `down`, `(T,) bool`,
one value per control step (step k is time `k * 20 ms`), e.g. `button_pressed` of the
password tasks. A press is a maximal run of True steps, `[on, off)` in step indices.

- Window coverage: a sampler that looks every `stride` steps, starting at any phase, sees a
  press iff one of its sample steps falls in `[on, off)`; it sees it at every phase iff the
  press lasts at least `stride` steps.
- Clock predictability: how well elapsed time alone (with the task vector) tells the press
  count. `clock_predict` is the nearest-neighbour vote over same-task-vector training demos at
  the same elapsed time; `clock_score` scores it at the decision points (the step each press
  is released, when the next button must be chosen) and on a regular grid.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np


def press_intervals(down: Sequence[bool] | np.ndarray) -> list[tuple[int, int]]:
    """The presses in `down` as `[on, off)` step ranges; a press still down at the end has
    `off = len(down)`."""
    d = np.concatenate([[False], np.asarray(down, bool), [False]])
    edges = np.flatnonzero(d[1:] != d[:-1])
    return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def press_counts(down: Sequence[bool] | np.ndarray) -> np.ndarray:
    """`(T,) int64`: presses begun at or before each step (the password tasks' count)."""
    d = np.asarray(down, bool)
    rising = d & ~np.concatenate([[False], d[:-1]])
    return np.cumsum(rising, dtype=np.int64)


def phase_coverage(on: int, off: int, stride: int) -> float:
    """The fraction of the `stride` sampling phases whose samples see the press `[on, off)`."""
    return min(max(off - on, 0), stride) / stride


def window_coverage(presses: Sequence[tuple[int, int]], stride: int) -> float:
    """The fraction of `presses` seen by a `stride`-step sampler at every phase (1.0 if none)."""
    if not presses:
        return 1.0
    return sum(phase_coverage(a, b, stride) == 1.0 for a, b in presses) / len(presses)


def sampled_onsets(down: Sequence[bool] | np.ndarray, stride: int, phase: int) -> int:
    """Rising edges a sampler sees looking at steps `phase, phase + stride, ...` (the value
    before its first look counts as False)."""
    seen = np.asarray(down, bool)[phase::stride]
    return int(np.sum(seen & ~np.concatenate([[False], seen[:-1]])))


def clock_predict(curves: Sequence[np.ndarray], step: int) -> int:
    """The press count most training `curves` (`(T_i,) int` count per step) show at `step`;
    a curve that has ended keeps its final count. Ties go to the smaller count."""
    votes = [int(c[min(step, len(c) - 1)]) for c in curves]
    return int(np.bincount(votes).argmax())


@dataclass(frozen=True)
class ClockScore:
    """How often the elapsed-time predictor gets the press count right."""

    #: Decision points (press releases) scored, and how many were right.
    decisions: int
    decisions_right: int
    #: Episodes scored, and how many had every decision right.
    episodes: int
    episodes_all_right: int
    #: Grid samples (every `grid` steps) scored, and how many were right.
    samples: int
    samples_right: int
    #: Held-out episodes skipped because no training demo had their task vector.
    skipped: int

    @property
    def decision_rate(self) -> float:
        return self.decisions_right / max(self.decisions, 1)

    @property
    def all_right_rate(self) -> float:
        return self.episodes_all_right / max(self.episodes, 1)

    @property
    def sample_rate(self) -> float:
        return self.samples_right / max(self.samples, 1)


def clock_score(
    train: Mapping[str, Sequence[np.ndarray]],
    held_out: Sequence[tuple[str, np.ndarray]],
    grid: int = 25,
) -> ClockScore:
    """Score `clock_predict` on `held_out` episodes.

    train: task-vector key (e.g. the password) -> the count curves of its training demos.
    held_out: `(key, down)` per episode, `down` `(T,) bool`. Decision points are the release
    steps of the episode's presses (the count there is the number entered so far); grid
    samples are steps `0, grid, 2 * grid, ...` (25 steps = 0.5 s).
    """
    dec = dec_ok = eps = eps_ok = smp = smp_ok = skipped = 0
    for key, down in held_out:
        curves = train.get(key, ())
        if not curves:
            skipped += 1
            continue
        counts = press_counts(down)
        releases = [off for _, off in press_intervals(down) if off < len(down)]
        right = [clock_predict(curves, t) == counts[t] for t in releases]
        dec, dec_ok = dec + len(right), dec_ok + sum(right)
        eps, eps_ok = eps + 1, eps_ok + all(right)
        grid_ok = [clock_predict(curves, t) == counts[t] for t in range(0, len(down), grid)]
        smp, smp_ok = smp + len(grid_ok), smp_ok + sum(grid_ok)
    return ClockScore(dec, dec_ok, eps, eps_ok, smp, smp_ok, skipped)
