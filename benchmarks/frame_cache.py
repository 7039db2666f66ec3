"""Cold frame-cache build of a LeRobot dataset: one process (the serial load) vs N workers.

Writes a LeRobot v3.0 dataset like a lab's (by default 50 episodes, 2 cameras, 640x480,
30 fps, 6 s: 18,000 frames, AV1 as LeRobot writes it, textured so frames cost what camera
frames cost to decode), then, in the same process, loads it the way `bpp-train` does
(`trainer.train.loop.load_episodes`) into a fresh cache once per `--workers` value, and once
more warm. Prints a table of wall time, frames decoded per second and the speed-up over
the first `--workers` value (1: the serial path every run took before workers existed).

    python benchmarks/frame_cache.py [--episodes 50] [--seconds 6] [--workers 1,2]
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.tasks import get_task
from tests.formats_factory import LeRobotSpec, write_lerobot
from trainer.core.config import TrainConfig
from trainer.train.loop import load_episodes

os.environ.setdefault("SVT_LOG", "1")  # the AV1 encoder's errors only, not its settings


def load(root: Path, cache: Path, workers: int, image_size: int) -> float:
    """Seconds to load every episode of `root` as bpp-train does, with `workers`."""
    cfg = TrainConfig(method="current", image_size=image_size, num_workers=workers)
    t0 = time.perf_counter()
    load_episodes([root], cfg, get_task("fixed_password"), cache)
    return time.perf_counter() - t0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--seconds", type=float, default=6.0)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--size", default="480x640", help="HxW of the recorded frames")
    p.add_argument("--codec", default="libsvtav1", help="libsvtav1 (AV1) or libx264")
    p.add_argument("--image-size", type=int, default=32, help="the training resolution")
    p.add_argument("--workers", default="1,2", help="comma-separated --num-workers values")
    args = p.parse_args()
    h, w = (int(x) for x in args.size.split("x"))
    spec = LeRobotSpec(
        version="v3.0",
        episodes=args.episodes,
        cams=("cam_high", "cam_wrist"),
        duration_s=args.seconds,
        fps=args.fps,
        size=(h, w),
        gop=2,  # LeRobot's encoder default
        codec=args.codec,
        textured=True,
    )
    frames = args.episodes * len(spec.cams) * round(args.seconds * args.fps)
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        root = write_lerobot(Path(tmp) / "ds", spec)
        print(
            f"wrote {args.episodes} episodes, {frames} frames ({args.codec}, {h}x{w}) in "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )
        rows = []
        for n in (int(x) for x in args.workers.split(",")):
            rows.append(
                (
                    f"{n} worker{'s' if n > 1 else ''}, cold",
                    load(root, Path(tmp) / f"c{n}", n, args.image_size),
                )
            )
        rows.append(("warm (cached)", load(root, Path(tmp) / f"c{n}", n, args.image_size)))
    base = rows[0][1]
    print(f"\n{'build':<20} {'seconds':>8} {'frames/s':>9} {'speed-up':>9}")
    for name, sec in rows:
        print(f"{name:<20} {sec:>8.1f} {frames / sec:>9.0f} {base / sec:>8.2f}x")
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(f"\npeak RSS of this process {rss:.0f} MB (workers not counted)")


if __name__ == "__main__":
    main()
