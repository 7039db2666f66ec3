"""Pre-checks for the shifted evaluation: does elapsed time give the task state away, and does a
1 s-stride window see every press? Physics only (no cameras), minutes on 2 cores.

    python benchmarks/shift_prechecks.py [--task variable_password] [--seeds 300]
        [--held-out 120] [--per-style 60]

(a) Clock predictability. Expert rollouts of seeds `0 .. seeds-1` (training) and the next
`held-out` seeds (evaluation), each seed's operator style chosen round-robin like
`bpp-sim record`. At each decision point of an evaluation episode (the step each press is
released, when the next button must be chosen) and every 0.5 s, the press count is predicted
from elapsed time and the task vector alone: the vote of the training demos with the same task
vector at the same elapsed time (`sim.timing.clock_predict`). Rows: the original script alone
(the demos before styles), the training mix, and the training mix scored on the held-out
style. Lower is better: the goal is at most 0.40 of episodes with every decision right on the
training mix.

(b) Per style: expert success, episode length, the shortest press (button down) and gap
between presses, and window coverage: the fraction of presses a 1 s-stride sampler sees at
every phase offset (`sim.timing.window_coverage`; goal >= 99%).
"""

from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

import sim
from sim.env import CONTROL_HZ
from sim.styles import HELD_OUT, STYLES, TRAINING_MIX, parse_styles, style_for_seed
from sim.timing import ClockScore, clock_score, press_counts, press_intervals, window_coverage

#: The naive history window's stride, control steps (1 s).
WINDOW_STRIDE = CONTROL_HZ
#: Grid of the 0.5 s clock samples, control steps.
GRID = CONTROL_HZ // 2


@dataclass(frozen=True)
class Rollout:
    """One physics-only expert episode. down: `(T + 1,) bool` keyframe signal per control
    step (the initial state first); key: the task vector, as hex bytes."""

    seed: int
    style: str
    key: str
    down: np.ndarray
    success: bool


class Rollouts:
    """Expert rollouts of one task, run once per (seed, style) and reused."""

    def __init__(self, task: str) -> None:
        self.task = task
        self.env = sim.make_env(task, render=False)
        self.signal = self.env.spec.signal
        self._cache: dict[tuple[int, str], Rollout] = {}

    def get(self, seed: int, style: str) -> Rollout:
        if (seed, style) not in self._cache:
            env = self.env
            obs = env.reset(seed=seed)
            policy = env.expert(style)
            down = [obs.signals[self.signal]]
            while not env.done:
                obs = env.step(policy(obs))
                down.append(obs.signals[self.signal])
            self._cache[seed, style] = Rollout(
                seed, style, env.task_vector.tobytes().hex(), np.asarray(down, bool), env.success
            )
        return self._cache[seed, style]


def clock_row(
    runs: Rollouts,
    train: Sequence[int],
    train_styles: Sequence[str],
    held_out: Sequence[int],
    eval_styles: Sequence[str],
) -> ClockScore:
    """Train on `train` seeds (styles round-robin over `train_styles`), score on `held_out`
    seeds (round-robin over `eval_styles`)."""
    curves: dict[str, list[np.ndarray]] = defaultdict(list)
    for i, seed in enumerate(train):
        r = runs.get(seed, style_for_seed(train_styles, i))
        curves[r.key].append(press_counts(r.down))
    test = []
    for i, seed in enumerate(held_out):
        r = runs.get(seed, style_for_seed(eval_styles, i))
        test.append((r.key, r.down))
    return clock_score(curves, test, grid=GRID)


@dataclass(frozen=True)
class StyleRow:
    style: str
    episodes: int
    success: float
    mean_s: float
    max_s: float
    min_down_s: float
    min_gap_s: float
    coverage: float


def style_row(runs: Rollouts, style: str, seeds: Sequence[int]) -> StyleRow:
    rs = [runs.get(s, style) for s in seeds]
    presses = [iv for r in rs for iv in press_intervals(r.down)]
    gaps = [
        b[0] - a[1]
        for r in rs
        for a, b in zip(press_intervals(r.down), press_intervals(r.down)[1:], strict=False)
    ]
    lengths = [(len(r.down) - 1) / CONTROL_HZ for r in rs]
    return StyleRow(
        style=style,
        episodes=len(rs),
        success=sum(r.success for r in rs) / len(rs),
        mean_s=float(np.mean(lengths)),
        max_s=max(lengths),
        min_down_s=min(b - a for a, b in presses) / CONTROL_HZ,
        min_gap_s=(min(gaps) / CONTROL_HZ) if gaps else float("nan"),
        coverage=window_coverage(presses, WINDOW_STRIDE),
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="variable_password")
    ap.add_argument("--seeds", type=int, default=300, help="training seeds (default 300)")
    ap.add_argument("--held-out", type=int, default=120, help="evaluation seeds (default 120)")
    ap.add_argument("--per-style", type=int, default=60, help="seeds per style in (b)")
    ap.add_argument("--mix", type=parse_styles, default=TRAINING_MIX, help="training mix")
    args = ap.parse_args()
    runs = Rollouts(args.task)
    train = list(range(args.seeds))
    held = list(range(args.seeds, args.seeds + args.held_out))
    t0 = time.perf_counter()
    print(
        f"{args.task}: {args.seeds} training + {args.held_out} held-out seeds, "
        f"physics only, {os.cpu_count()} CPUs"
    )
    print("\n(a) press count from elapsed time + task vector (lower = less of a clock)")
    head = (
        f"{'train -> evaluate':42s} {'decisions':>9s} {'right':>6s} {'all right':>9s} "
        f"{'0.5 s grid':>10s} {'skipped':>7s}"
    )
    print(head + "\n" + "-" * len(head))
    mix = tuple(args.mix)
    rows = [
        ("original", ("original",), ("original",)),
        (",".join(mix), mix, mix),
        (",".join(mix), mix, HELD_OUT),
    ]
    scores = {}
    for name, tr, ev in rows:
        sc = clock_row(runs, train, tr, held, ev)
        scores[name, ev] = sc
        label = f"{name} -> {','.join(ev) if ev != tr else 'same'}"
        print(
            f"{label:42s} {sc.decisions:9d} {sc.decision_rate:6.2f} "
            f"{sc.all_right_rate:9.2f} {sc.sample_rate:10.2f} {sc.skipped:7d}"
        )
    steady, mixed = scores["original", ("original",)], scores[",".join(mix), mix]
    print(
        f"all-decisions-right ratio mix / original: "
        f"{mixed.all_right_rate / max(steady.all_right_rate, 1e-9):.2f} "
        f"(goal: mix <= 0.40; {'met' if mixed.all_right_rate <= 0.40 else 'NOT met'})"
    )
    print(f"\n(b) per style, {args.per_style} seeds each; window = 1 s stride, every phase")
    head = (
        f"{'style':11s} {'success':>7s} {'mean s':>6s} {'max s':>6s} {'horizon':>7s} "
        f"{'min down s':>10s} {'min gap s':>9s} {'coverage':>8s}"
    )
    print(head + "\n" + "-" * len(head))
    horizon = sim.TASKS[args.task].horizon_s
    for style in STYLES:
        r = style_row(runs, style, range(args.per_style))
        tag = " (held out)" if style in HELD_OUT else ""
        print(
            f"{style:11s} {100 * r.success:6.0f}% {r.mean_s:6.1f} {r.max_s:6.1f} {horizon:7.0f} "
            f"{r.min_down_s:10.2f} {r.min_gap_s:9.2f} {100 * r.coverage:7.1f}%{tag}"
        )
    print(f"\n{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
