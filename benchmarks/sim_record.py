"""Episodes recorded per minute per sim task, split into physics, render and JPEG encode time.

    python benchmarks/sim_record.py [--episodes 3] [--image-size 128] [--style steady]

Each task records the same seeds twice in this process: once with `bpp-sim record`'s code path
(`sim.record.record_episode`) and once as a physics-and-expert-only baseline (no cameras, no
file), so the ratio column shows what cameras and recording cost on top of simulation. The
expert runs in one operator style (default `steady`, the original script, so numbers stay
comparable with earlier runs; slower styles make longer episodes).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import sim
from sim.record import record_episode
from sim.styles import STYLES


def baseline_s(task: str, seeds: list[int], style: str = "steady") -> float:
    """Wall seconds to run the expert on `seeds` without rendering or writing."""
    env = sim.make_env(task, render=False)
    t0 = time.perf_counter()
    for s in seeds:
        obs = env.reset(seed=s)
        policy = env.expert(style)
        while not env.done:
            obs = env.step(policy(obs))
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=3)
    ap.add_argument("--image-size", type=int, default=128)
    ap.add_argument("--style", default="steady", choices=sorted(STYLES))
    args = ap.parse_args()
    seeds = list(range(args.episodes))
    print(
        f"{args.episodes} episodes per task, {args.image_size} px, 2 cameras at 15 Hz, "
        f"{os.cpu_count()} CPUs, MUJOCO_GL={os.environ.get('MUJOCO_GL')}, style {args.style}"
    )
    head = (
        f"{'task':22s} {'sim s/ep':>8s} {'wall s/ep':>9s} {'eps/min':>8s} {'physics':>8s} "
        f"{'render':>7s} {'encode':>7s} {'other':>6s} {'MB/ep':>6s} {'MB/30s':>6s} "
        f"{'vs phys-only':>12s}"
    )
    print(head)
    print("-" * len(head))
    with tempfile.TemporaryDirectory() as tmp:
        for task in sim.list_tasks():
            base = baseline_s(task, seeds, args.style)
            env = sim.make_env(task, image_size=args.image_size)
            res = []
            t0 = time.perf_counter()
            for s in seeds:
                res.append(
                    record_episode(task, s, Path(tmp), env=env, keep_failed=True, style=args.style)
                )
            wall = time.perf_counter() - t0
            env.close()
            n = len(res)
            sim_s = sum(r.duration_s for r in res) / n
            mb = sum(r.path.stat().st_size for r in res if r.path) / n / 1e6
            parts = [
                sum(getattr(r, k) for r in res) / wall
                for k in ("physics_s", "render_s", "encode_s", "other_s")
            ]
            print(
                f"{task:22s} {sim_s:8.1f} {wall / n:9.2f} {60 * n / wall:8.1f} "
                + " ".join(f"{100 * p:6.0f}%" for p in parts[:3])
                + f" {100 * parts[3]:5.0f}%"
                + f" {mb:6.2f} {mb * 30 / sim_s:6.2f} {wall / base:11.1f}x"
            )
    print("physics includes the tasks' per-step logic; other = expert, messages, MCAP writing.")


if __name__ == "__main__":
    main()
