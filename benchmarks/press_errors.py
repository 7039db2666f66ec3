"""Where a trained password-task policy goes wrong: each wrong press against the right cap.

    python benchmarks/press_errors.py runs/fp/oracle_96k_p4 --episodes 30 --seed 300000

Rolls the run's EMA policy out as bpp-eval does (the stub detector at the run's training
latency for bpp) on `--episodes` seeds from `--seed`, and for every episode prints the
presses against the password, and for each wrong press its position, the digit it should
have been, the digit pressed and the distance between the two caps (cm). The summary
counts the wrong presses by distance in cap spacings: the adjacent cap (one spacing) may be
an aim that fell short, a diagonal or farther cap is a wrong choice of cap; a press of the
same wrong digit as the press before says the policy pressed where it was again. First
errors (each failed episode's first wrong press; the later ones may follow from it) are
counted apart. Use seeds apart from the test seeds (bpp-eval's 100,000 on) when the
answer informs a choice.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

os.environ.setdefault("MUJOCO_GL", "egl")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


@dataclass(frozen=True)
class WrongPress:
    """Press `index` (0-based) was `pressed` where the password has `wanted`; the two caps'
    centres are `distance_m` apart (m)."""

    index: int
    wanted: str
    pressed: str
    distance_m: float
    #: The press before it was the same digit (the policy pressed where it was again).
    repeat: bool
    #: The episode's first wrong press.
    first: bool


def wrong_presses(
    pressed: str, target: str, labels: list[str], positions: np.ndarray
) -> list[WrongPress]:
    """The wrong presses of `pressed` against `target`, position by position (the task's
    Hamming score); caps `labels[i]` sit at `positions[i]` ((N, 2) m). Presses missing at
    the end are not listed (they are no press, not a wrong one)."""
    where = {lab: np.asarray(positions[i], np.float64) for i, lab in enumerate(labels)}
    out: list[WrongPress] = []
    for k, (p, t) in enumerate(zip(pressed, target, strict=False)):
        if p != t:
            d = float(np.linalg.norm(where[p] - where[t]))
            out.append(WrongPress(k, t, p, d, k > 0 and pressed[k - 1] == p, not out))
    return out


def cap_spacing(positions: np.ndarray) -> float:
    """The smallest distance between two caps' centres of `positions` ((N, 2) m), m."""
    pos = np.asarray(positions, np.float64)
    d = np.linalg.norm(pos[:, None] - pos[None], axis=-1)
    return float(d[~np.eye(len(pos), dtype=bool)].min())


def summarize(errors: list[WrongPress], spacing_m: float) -> dict[str, int]:
    """Counts of `errors` by distance: the adjacent cap (within 1.2 spacings of `spacing_m`,
    m), farther; those repeating the press before; and the first errors of episodes."""
    adjacent = [e.distance_m < 1.2 * spacing_m for e in errors]
    first = [e for e in errors if e.first]
    return {
        "wrong presses": len(errors),
        "on the adjacent cap": sum(adjacent),
        "on a diagonal or farther cap": len(errors) - sum(adjacent),
        "same digit as the press before": sum(e.repeat for e in errors),
        "first errors": len(first),
        "first errors, adjacent cap": sum(e.distance_m < 1.2 * spacing_m for e in first),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run", type=Path, help="a bpp-train run folder of a password task")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--seed", type=int, default=300_000, help="first seed (validation seeds)")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from sim.tasks.password import PasswordEpisode
    from trainer.evaluation.evaluate import probe_setting
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    pol, task, env, det = probe_setting(args.run)
    errors: list[WrongPress] = []
    successes = 0
    spacing = 0.0
    try:
        for seed in range(args.seed, args.seed + args.episodes):
            r = run_episode(env, pol, task, seed, RolloutConfig(), det)
            st = env.task_state
            if not isinstance(st, PasswordEpisode):
                p.error(f"{args.run}: task {task.name} is not a password task")
            pressed = "".join(st.counter.pressed)
            wrong = wrong_presses(pressed, st.target, list(st.labels), st.positions)
            errors += wrong
            spacing = cap_spacing(st.positions)
            successes += bool(r.success)
            shown = ", ".join(
                f"#{e.index + 1} {e.wanted}->{e.pressed} {e.distance_m * 100:.1f} cm" for e in wrong
            )
            print(
                f"seed {seed}: {'success' if r.success else 'failure'} pressed {pressed or '-'} "
                f"password {st.target} {shown}".rstrip(),
                flush=True,
            )
    finally:
        env.close()
        if det is not None:
            det.close()
    print(f"\n{args.run}: {successes}/{args.episodes} succeeded")
    print(f"cap spacing {spacing * 100:.1f} cm")
    for k, v in summarize(errors, spacing).items():
        print(f"{k:<31} {v:>4}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
