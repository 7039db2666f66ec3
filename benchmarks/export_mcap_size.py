"""MCAP export of a LeRobot video episode: size against the source, raw frames vs packets.

Writes one LeRobot v3.0 episode of 2 cameras x `--fps` x `--seconds` (AV1 by default, as
LeRobot records; `--size` H,W; textured frames so the codec has work to do), labels it with
two keyframes, then writes it as MCAP twice:

- raw: every decoded frame as a sensor_msgs/Image rgb8 (what `bpp-label export --to mcap`
  wrote before frames stayed compressed);
- packets: `labeler.export.export_mcap` (foxglove.CompressedVideo, the MP4's packets).

Prints a table of bytes and the ratio to the source dataset's bytes.

    python benchmarks/export_mcap_size.py [--seconds 10] [--fps 30] [--size 240,320]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.readers import open_episode
from data_schemas.sidecar import load
from data_schemas.writer import McapEpisodeWriter
from labeler.export import export_mcap
from tests.formats_factory import LeRobotSpec, write_keyframes, write_lerobot

NS = 1_000_000_000


def write_raw(src: Path, out: Path) -> None:
    """Every message as the reader gives it (video frames decoded to rgb8 Images)."""
    with open_episode(src) as ep, McapEpisodeWriter(out) as w:
        for topic in sorted(ep.topics):
            for t, msg in ep.reader.iter_topic(topic):
                w.write(topic, ep.topics[topic].msgtype, t, msg)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--fps", type=int, default=30)
    ap.add_argument("--size", default="240,320", help="H,W")
    ap.add_argument("--codec", default="libsvtav1")
    args = ap.parse_args()
    h, w = (int(x) for x in args.size.split(","))
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        spec = LeRobotSpec(
            version="v3.0",
            episodes=1,
            duration_s=args.seconds,
            fps=args.fps,
            size=(h, w),
            codec=args.codec,
            gop=2 * args.fps,
            textured=True,
        )
        root = write_lerobot(tmp / "ds", spec)
        ep = root / "episode_000000"
        side = load(write_keyframes(ep, "drawer_search", (NS, 2 * NS)))
        source = sum(p.stat().st_size for p in root.rglob("*") if p.is_file())
        rows = [("source (LeRobot dataset)", source, 0.0)]
        t0 = time.perf_counter()
        write_raw(ep, tmp / "raw.mcap")
        rows.append(
            (
                "MCAP, raw rgb8 frames (before)",
                (tmp / "raw.mcap").stat().st_size,
                time.perf_counter() - t0,
            )
        )
        t0 = time.perf_counter()
        export_mcap(ep, side, tmp / "packets.mcap")
        rows.append(
            (
                "MCAP, CompressedVideo packets (now)",
                (tmp / "packets.mcap").stat().st_size,
                time.perf_counter() - t0,
            )
        )
    print(f"episode: {args.seconds:g} s x {args.fps} fps, 2 cameras {w}x{h}, {args.codec}")
    print(f"{'file':<38} {'bytes':>13} {'x source':>9} {'write s':>8}")
    for name, size, secs in rows:
        print(f"{name:<38} {size:>13,} {size / source:>9.2f} {secs:>8.2f}")
    print(f"raw / packets: {rows[1][1] / rows[2][1]:.1f}x smaller now")


if __name__ == "__main__":
    main()
