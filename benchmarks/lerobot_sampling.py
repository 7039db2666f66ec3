"""1 Hz sampling of a LeRobot episode from MP4: seek + forward decoding vs decoding every frame.

Writes one LeRobot v3.0 dataset episode of 3 cameras x `--fps` x `--seconds` (H.264,
`--size`, for each keyframe interval in `--gops`: LeRobot's encoder default is 2; 48 puts
the 1 Hz times between keyframes, where forward decoding matters), then, in
the same process:

- baseline: decode every frame of every camera with PyAV and keep the 1 Hz ones;
- batched: `Episode.frames(camera, all 1 Hz times)` per camera (what the labeler's planner
  does);
- per query: one `Episode.frames(camera, [t])` call per query time (the viewer's pattern).

Reports wall time (best of `--repeat`), frames decoded, frames decoded per query (one query
= one time, all cameras) and the speed-up over the baseline.

    python benchmarks/lerobot_sampling.py [--seconds 60] [--fps 30] [--gops 2,30,48]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import av

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.readers import open_episode
from tests.formats_factory import LeRobotSpec, write_lerobot

CAMS = ("cam_high", "cam_left_wrist", "cam_right_wrist")


def baseline(root: Path, rate_hz: float) -> tuple[float, int, int]:
    """Decode every frame; returns (seconds, frames decoded, frames kept)."""
    t0 = time.perf_counter()
    decoded = kept = 0
    for cam in CAMS:
        path = root / "videos" / f"observation.images.{cam}" / "chunk-000" / "file-000.mp4"
        next_t = 0.0
        with av.open(str(path)) as c:
            for fr in c.decode(c.streams.video[0]):
                decoded += 1
                if fr.time is not None and fr.time >= next_t - 1e-6:
                    fr.to_ndarray(format="rgb24")
                    kept += 1
                    next_t += 1.0 / rate_hz
    return time.perf_counter() - t0, decoded, kept


def sampled(root: Path, rate_hz: float, batched: bool) -> tuple[float, int, int, int]:
    """Frames at 1 Hz through the reader; returns (seconds, decoded, seeks, frames)."""
    t0 = time.perf_counter()
    with open_episode(root / "episode_000000") as ep:
        step = round(1e9 / rate_hz)
        times = list(range(ep.start_ns, ep.end_ns + 1, step))
        got = 0
        for topic in ep.image_topics():
            want = sorted({t for q in times if (t := ep.frame_time_at(topic, q)) is not None})
            if batched:
                got += len(ep.frames(topic, want))
            else:
                got += sum(len(ep.frames(topic, [t])) for t in want)
        reader = ep.reader
        videos = [reader.video(f"observation.images.{c}") for c in CAMS]  # type: ignore[attr-defined]
        decoded = sum(v.frames_decoded for v in videos)
        seeks = sum(v.seeks for v in videos)
    return time.perf_counter() - t0, decoded, seeks, got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--size", default="320x240", help="WxH")
    ap.add_argument("--gops", default="2,30,48", help="keyframe intervals to compare, frames")
    ap.add_argument("--rate", type=float, default=1.0, help="query rate, Hz")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()
    w, h = (int(v) for v in args.size.split("x"))
    queries = int(args.seconds * args.rate)
    print(
        f"LeRobot v3.0 episode: {len(CAMS)} cameras x {args.fps} fps x {args.seconds:g} s, "
        f"{w}x{h} H.264; {args.rate:g} Hz queries ({queries} times x {len(CAMS)} cameras)"
    )
    print(
        f"{'gop':>4} {'method':<10} {'best s':>8} {'decoded':>8} {'seeks':>6} "
        f"{'dec/query':>10} {'speed-up':>9}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for gop in (int(g) for g in args.gops.split(",")):
            spec = LeRobotSpec(
                version="v3.0",
                episodes=1,
                cams=CAMS,
                duration_s=args.seconds,
                fps=args.fps,
                size=(h, w),
                gop=gop,
                textured=True,
            )
            root = write_lerobot(Path(tmp) / f"ds_gop{gop}", spec)
            base = [baseline(root, args.rate) for _ in range(args.repeat)]
            b_s = min(r[0] for r in base)
            b_dec = base[0][1]
            print(
                f"{gop:>4} {'baseline':<10} {b_s:>8.3f} {b_dec:>8} {'-':>6} "
                f"{b_dec / queries:>10.1f} {1.0:>8.1f}x"
            )
            for name, batched in (("batched", True), ("per query", False)):
                runs = [sampled(root, args.rate, batched) for _ in range(args.repeat)]
                s = min(r[0] for r in runs)
                _, dec, seeks, got = runs[0]
                assert got >= queries * len(CAMS), got
                print(
                    f"{gop:>4} {name:<10} {s:>8.3f} {dec:>8} {seeks:>6} "
                    f"{dec / queries:>10.1f} {b_s / s:>8.1f}x"
                )


if __name__ == "__main__":
    main()
