"""Where a trained password-task policy goes wrong: each wrong press against the right cap.

    python benchmarks/press_errors.py runs/fp/oracle_96k_p4 --episodes 30 --seed 300000

Rolls the run's EMA policy out as bpp-eval does (the stub detector at the run's training
latency for bpp) on `--episodes` seeds from `--seed`, and for every episode prints the
presses against the password, and for each wrong press its position, the digit it should
have been, the digit pressed and how many cap spacings apart the two caps are. The summary
counts the wrong presses: on the adjacent cap (one spacing: an aim that fell short, or a
wrong choice), on a diagonal or farther cap (a wrong choice), on the cap pressed just
before (the policy pressed where it was again); each failed episode's first wrong press
(the later ones may follow from it) against how many of those a wrong cap drawn at random
would put on an adjacent cap; and presses missing when the episode ended (wrong in the
score, no press here); and how many episodes were right through each press of the
password (where they fall off: a policy that counts but cannot find a digit's cap stops at
that digit). Use seeds apart from the test seeds (bpp-eval's 100,000 on) when
the answer informs a choice.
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


#: A wrong cap within this many cap spacings of the right one is "adjacent" (one spacing
#: in a row or column; a diagonal is 1.41).
ADJACENT_SPACINGS = 1.2


@dataclass(frozen=True)
class WrongPress:
    """Press `index` (0-based) was `pressed` where the password has `wanted`; the two caps'
    centres are `spacings` cap spacings apart."""

    index: int
    wanted: str
    pressed: str
    spacings: float
    #: The cap pressed just before is the one pressed again (the policy pressed where it was).
    repeat: bool
    #: The episode's first wrong press.
    first: bool
    #: Of the caps other than the right one, the share that are adjacent to it: how often a
    #: wrong cap drawn at random would be adjacent.
    adjacent_share: float


def cap_distances(positions: np.ndarray) -> np.ndarray:
    """Distances between the caps' centres of `positions` ((N, 2) m): (N, N) m."""
    pos = np.asarray(positions, np.float64)
    return np.asarray(np.linalg.norm(pos[:, None] - pos[None], axis=-1))


def cap_spacing(positions: np.ndarray) -> float:
    """The smallest distance between two caps' centres of `positions` ((N, 2) m), m."""
    return _spacing(cap_distances(positions))


def _spacing(d: np.ndarray) -> float:
    return float(d[~np.eye(len(d), dtype=bool)].min())


def wrong_presses(
    pressed: str, target: str, labels: list[str], positions: np.ndarray
) -> list[WrongPress]:
    """The wrong presses of `pressed` against `target`, position by position (the task's
    Hamming score); caps `labels[i]` sit at `positions[i]` ((N, 2) m). Presses missing at
    the end are no press, not a wrong one: `missing_presses` counts them."""
    d = cap_distances(positions)
    apart = d / _spacing(d)  # (N, N) cap spacings
    where = {lab: i for i, lab in enumerate(labels)}
    out: list[WrongPress] = []
    for k, (p, t) in enumerate(zip(pressed, target, strict=False)):
        if p != t:
            row = np.delete(apart[where[t]], where[t])
            share = float(np.mean(row < ADJACENT_SPACINGS))
            repeat = k > 0 and pressed[k - 1] == p
            out.append(
                WrongPress(k, t, p, float(apart[where[t], where[p]]), repeat, not out, share)
            )
    return out


def missing_presses(pressed: str, target: str) -> int:
    """Presses of `target` never made (the episode ended first), each wrong in the score."""
    return max(0, len(target) - len(pressed))


def right_prefix(pressed: str, target: str) -> int:
    """How many of `target`'s presses `pressed` makes right before its first wrong or
    missing one (0 to len(target)): where in the password an episode went off."""
    n = 0
    for p, t in zip(pressed, target, strict=False):
        if p != t:
            break
        n += 1
    return n


def prefix_counts(prefixes: list[int], length: int) -> dict[str, int]:
    """Episodes whose presses were right up to at least press k, for k = 1 .. `length`
    (`prefixes`: each episode's `right_prefix`): where a policy's episodes fall off."""
    return {f"right through press {k}": sum(n >= k for n in prefixes) for k in range(1, length + 1)}


def summarize(errors: list[WrongPress], missing: list[int]) -> dict[str, float]:
    """Counts of `errors` (adjacent cap, farther, pressed again, episodes' first errors and
    the adjacent first errors a wrong cap drawn at random would give) and of `missing`
    presses (one count per episode)."""
    first = [e for e in errors if e.first]
    adjacent = sum(e.spacings < ADJACENT_SPACINGS for e in errors)
    return {
        "wrong presses": len(errors),
        "on the adjacent cap": adjacent,
        "on a diagonal or farther cap": len(errors) - adjacent,
        "on the cap pressed just before": sum(e.repeat for e in errors),
        "first errors": len(first),
        "first errors, adjacent cap": sum(e.spacings < ADJACENT_SPACINGS for e in first),
        "  expected at random": round(sum(e.adjacent_share for e in first), 1),
        "presses missing at the end": sum(missing),
        "episodes with presses missing": sum(m > 0 for m in missing),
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
    missing: list[int] = []
    prefixes: list[int] = []
    length = 0
    successes = 0
    try:
        env.reset(seed=args.seed)  # builds the episode's task logic, to check its kind first
        if not isinstance(env.task_state, PasswordEpisode):
            p.error(f"{args.run}: task {task.name} is not a password task (no caps to compare)")
        for seed in range(args.seed, args.seed + args.episodes):
            r = run_episode(env, pol, task, seed, RolloutConfig(), det)
            st = env.task_state
            assert isinstance(st, PasswordEpisode)  # checked above; the task does not change
            pressed = "".join(st.counter.pressed)
            wrong = wrong_presses(pressed, st.target, list(st.labels), st.positions)
            errors += wrong
            missing.append(missing_presses(pressed, st.target))
            prefixes.append(right_prefix(pressed, st.target))
            length = len(st.target)
            successes += bool(r.success)
            shown = ", ".join(
                f"#{e.index + 1} {e.wanted}->{e.pressed} {e.spacings:.2f} spacings" for e in wrong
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
    for k, v in {**summarize(errors, missing), **prefix_counts(prefixes, length)}.items():
        print(f"{k:<31} {v:>5g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
