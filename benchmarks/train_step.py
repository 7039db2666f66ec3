"""Training step time per method (current, naive, ptp, bpp, oracle) on the small preset.

All methods run in this one process on the same synthetic episodes (drawer_search-like:
2 cameras at 15 Hz, 40 s, keyframes at 8/18/28 s, naive window 25 s / 5 s = 5 frames) with
the same batch size. For each method it reports the model step time (batches collated
beforehand, so only forward/backward/optimizer/EMA are timed), the loader time per batch
(collate from the memory-mapped frame cache), frames encoded per batch, and ratios to
`current`. Paper (Drawer Search training hours): bpp 1.29x current, naive 2.18x current.
Methods are timed step by step in turn (interleaved) and the fastest step is reported, so
other jobs on a shared machine skew all methods alike and as little as possible.

    .venv/bin/python benchmarks/train_step.py [--rounds 20] [--groups 1,8] [--bf16]
        [--precision fp32|bf16] [--threads N] [--episodes 12]
        [--data DEMOS --task variable_password --preset small --camera TOPIC]
        [--image-encoder patch --feature-stride 4]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.cli_flags import add_flags, typed_values
from data_schemas.tasks import get_task
from tests.trainer.factory import write_episode, write_sidecar
from trainer.cli import FLAGS
from trainer.core.config import TrainConfig, make_config
from trainer.data.dataset import BatchPlan
from trainer.train.loop import Trainer, build_dataset

KEYFRAMES_S = (8.0, 18.0, 28.0)
#: The config fields timed at other than the preset's value when given.
ENCODER_FLAGS = tuple(f for f in FLAGS if f.field in ("image_encoder", "feature_stride"))


def make_episodes(root: Path, n: int) -> Path:
    d = root / "eps"
    d.mkdir(parents=True)
    for i in range(n):
        ep = write_episode(
            d / f"ep_{i:02d}.mcap",
            seed=i,
            duration_s=40.0,
            px=96,
            keyframes_s=KEYFRAMES_S,
            task="drawer_search",
        )
        write_sidecar(ep, "drawer_search", KEYFRAMES_S)
    return d


def setup(
    data: Path,
    cache: Path,
    method: str,
    steps: int,
    precision: str,
    group: int,
    task_name: str = "drawer_search",
    preset: str = "small",
    cameras: tuple[str, ...] | None = None,
    **overrides: Any,
) -> dict[str, Any]:
    """Dataset, trainer and pre-collated batches for one method; loader time measured.
    `overrides` are further config fields (image_encoder, feature_stride)."""
    task = get_task(task_name)
    cfg = make_config(
        preset,
        task=task.name,
        method=method,
        precision=precision,
        episode_group=group,
        cameras=cameras,
        **overrides,
    )
    ds, cams = build_dataset([data], cfg, task, cache)
    plan = BatchPlan(len(ds), cfg.batch_size, cfg.seed, episode_of=ds.index["ep"], group=group)
    t0 = time.perf_counter()
    batches = [ds.collate([ds[int(i)] for i in plan.batch(s)]) for s in range(steps)]
    load_s = (time.perf_counter() - t0) / len(batches)
    trainer = Trainer(cfg, ds.stats, len(cams), torch.device("cpu"))
    trainer.step(batches[0], 0)  # first step allocates
    frames = statistics.mean(sum(f.shape[0] for f in b["frames"]) for b in batches)
    return {"trainer": trainer, "batches": batches, "load_s": load_s, "frames": frames, "times": []}


def measure(runs: dict[tuple[int, str], dict[str, Any]], rounds: int) -> None:
    """Interleave methods step by step so machine load hits all of them alike."""
    for r in range(rounds):
        for run in runs.values():
            b = run["batches"][r % len(run["batches"])]
            t = time.perf_counter()
            run["trainer"].step(b, r + 1)
            run["times"].append(time.perf_counter() - t)


def as_trained(
    runs: dict[tuple[int, str], dict[str, Any]], methods: list[str], preset: str
) -> None:
    """The ratios as bpp-train runs them: each method at the episode_group its preset gives
    it (bpp groups its samples, the others shuffle plainly), where that group was measured."""
    group = {m: make_config(preset, method=m).episode_group for m in methods}
    step = {m: min(runs[(g, m)]["times"]) for m, g in group.items() if (g, m) in runs}
    if not {"current", "naive", "bpp"} <= step.keys():
        return
    at = ", ".join(f"{m} at episode_group {group[m]}" for m in ("current", "naive", "bpp"))
    print(
        f"\nas trained ({at}): naive / bpp = {step['naive'] / step['bpp']:.2f} (goal >= 1.7); "
        f"bpp / current = {step['bpp'] / step['current']:.2f} (goal <= 1.3)"
    )


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=6, help="distinct batches per method")
    ap.add_argument("--rounds", type=int, default=15, help="timed steps per method")
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--precision", default="fp32", choices=["fp32", "bf16"])
    ap.add_argument(
        "--groups", default="1,8", help="episode_group values; every method is measured at each"
    )
    ap.add_argument("--methods", default="current,naive,ptp,bpp,oracle")
    ap.add_argument(
        "--bf16", action="store_true", help="also time every method under bf16 autocast"
    )
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch CPU threads")
    ap.add_argument("--data", type=Path, help="recorded, labeled episodes instead of synthetic")
    ap.add_argument("--task", default="drawer_search", help="task of --data")
    ap.add_argument("--preset", default="small")
    ap.add_argument("--camera", action="append", help="image topic (repeatable; default all)")
    # bpp-train's own flags for these fields: the same help, type and choices, unset unless typed.
    add_flags(ap, TrainConfig, ENCODER_FLAGS, partial=True)
    args = ap.parse_args()
    enc = typed_values(args, ENCODER_FLAGS)
    torch.set_num_threads(args.threads)
    groups = [int(g) for g in args.groups.split(",")]
    methods = args.methods.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        t = time.perf_counter()
        data = args.data or make_episodes(root, args.episodes)
        task = args.task if args.data else "drawer_search"
        cams = tuple(args.camera) if args.camera else None
        print(
            f"{data}: ready in {time.perf_counter() - t:.1f} s; "
            f"torch threads={torch.get_num_threads()} precision={args.precision} "
            f"batch=32 preset={args.preset} task={task}, {args.rounds} interleaved rounds"
        )

        def one(m: str, precision: str, g: int) -> dict[str, Any]:
            return setup(
                data, root / "cache", m, args.steps, precision, g, task, args.preset, cams, **enc
            )

        runs = {(g, m): one(m, args.precision, g) for g in groups for m in methods}
        bf16 = methods if args.bf16 else []
        for m in bf16:  # the same batches under bf16 autocast, for the CPU precision choice
            runs[(-1, m)] = one(m, "bf16", groups[-1])
        t = time.perf_counter()
        measure(runs, args.rounds)
        print(f"measured in {time.perf_counter() - t:.1f} s")
    for g in groups:
        # The fastest of the interleaved steps: other processes on a shared machine only
        # add time, so the minimum best estimates the step's own cost.
        res = {m: runs[(g, m)] | {"step_s": min(runs[(g, m)]["times"])} for m in methods}
        base = res["current"]["step_s"] if "current" in res else res[methods[0]]["step_s"]
        print(
            f"\nepisode_group={g}\n{'method':<8} {'step ms':>8} {'x current':>10} "
            f"{'frames/batch':>13} {'load ms':>8} {'load/step':>10}"
        )
        for m, r in res.items():
            print(
                f"{m:<8} {r['step_s'] * 1e3:8.1f} {r['step_s'] / base:10.2f} "
                f"{r['frames']:13.1f} {r['load_s'] * 1e3:8.1f} "
                f"{r['load_s'] / r['step_s']:10.2f}"
            )
        if "bpp" in res and "naive" in res:
            print(
                f"naive / bpp = {res['naive']['step_s'] / res['bpp']['step_s']:.2f} "
                f"(goal >= 1.7); bpp / current = {res['bpp']['step_s'] / base:.2f} "
                "(goal <= 1.3)"
            )
    as_trained(runs, methods, args.preset)
    if bf16:
        print(f"\nbf16 autocast vs {args.precision} (episode_group={groups[-1]})")
        for m in bf16:
            a, b = min(runs[(groups[-1], m)]["times"]), min(runs[(-1, m)]["times"])
            print(
                f"{m:<8} {args.precision} {a * 1e3:7.1f} ms  bf16 {b * 1e3:7.1f} ms  "
                f"bf16/{args.precision} = {b / a:.2f}"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
