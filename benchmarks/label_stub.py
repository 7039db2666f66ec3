"""Stub labeling of long episodes: decode only what the queries need vs decode everything.

Writes N episodes of 3 cameras x 30 Hz x 90 s (320x240 JPEG) and labels them with the stub
at 1 Hz, through the real engine. The baseline, in the same process, is the naive labeler:
read every message of every camera and decode every JPEG, then pick the sampled frames.

    python benchmarks/label_stub.py [--episodes 2] [--seconds 90] [--fps 30]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas import messages as M
from data_schemas.hashing import episode_sha256
from data_schemas.images import encode_jpeg, frame_from_msg
from data_schemas.readers import open_episode
from data_schemas.tasks import Task
from data_schemas.writer import McapEpisodeWriter
from labeler.records import LabelConfig
from labeler.run import RunPlan, run
from labeler.vlm import make_backend
from labeler.vlm.base import BackendConfig

NS = 1_000_000_000
CAMS = ("/left_wrist/image/compressed", "/right_wrist/image/compressed", "/top/image/compressed")


def write_long_episode(path: Path, seconds: float, fps: float) -> int:
    """Write one episode; returns the number of camera frames."""
    rng = np.random.default_rng(0)
    # smooth random scenes: JPEG sizes like real camera frames (~15-25 KB at 320x240)
    base = [
        cv2.resize(
            (rng.random((60, 80, 3)) * 255).astype(np.uint8),
            (320, 240),
            interpolation=cv2.INTER_CUBIC,
        )
        for _ in CAMS
    ]
    frames = 0
    with McapEpisodeWriter(path) as w:
        n = int(seconds * fps)
        for i in range(n):
            t = round(i / fps * NS)
            for ci, cam in enumerate(CAMS):
                img = np.roll(base[ci], i * 3, axis=1)
                w.write(cam, M.COMPRESSED_IMAGE, t, M.compressed_image(t, encode_jpeg(img, 80)))
                frames += 1
            for j in range(int(50 / fps) or 1):
                tj = t + round(j / 50 * NS)
                w.write("/joint_states", M.JOINT_STATE, tj, M.joint_state(tj, ["a"], [0.0]))
                gt = '{"signals": {"drawer_open": %s}, "oracle": []}' % (
                    "true" if (i // int(fps * 10)) % 2 else "false"
                )
                w.write("/bpp/ground_truth", M.STRING, tj, M.string(gt))
    return frames


def baseline(paths: list[Path], rate_hz: float) -> tuple[float, int]:
    """Decode every frame of every camera, then sample. Returns (seconds, frames decoded)."""
    t0 = time.perf_counter()
    decoded = 0
    for p in paths:
        with open_episode(p) as ep:
            for cam in CAMS[:2]:
                times = [int(t) for t in ep.topics[cam].times_ns]
                msgs = ep.reader.fetch(cam, times)
                imgs = {}
                for t, m in msgs.items():
                    imgs[t] = frame_from_msg(M.COMPRESSED_IMAGE, m, t, str(p)).rgb()
                    decoded += 1
                # sampling after the fact: newest frame at or before each query
                q = np.arange(ep.start_ns, ep.end_ns + 1, int(NS / rate_hz))
                arr = np.array(sorted(imgs))
                idx = np.maximum(np.searchsorted(arr, q, side="right") - 1, 0)
                _ = [imgs[int(arr[i])] for i in idx]
    return time.perf_counter() - t0, decoded


def ours(paths: list[Path], rate_hz: float) -> tuple[float, float, int, int]:
    """The engine with the stub. Returns (seconds, of which hashing, queries, frames read)."""
    task = Task(
        name="bench",
        prompt="Is a drawer open?",
        signal="drawer_open",
        use_previous=True,
        rate_hz=rate_hz,
        cameras=("wrist",),
    )
    backend_cfg = BackendConfig(stub_signal="drawer_open")
    backend = make_backend("stub", backend_cfg)
    cfg = LabelConfig(task=task, rate_hz=rate_hz, concurrency=16, force=True)
    t0 = time.perf_counter()
    for p in paths:
        episode_sha256(p)
    hash_s = time.perf_counter() - t0
    outcome = run(
        RunPlan(cfg, "stub", backend_cfg, backend, quiet=True), [(p, p.parent) for p in paths]
    )
    results, dt = outcome.executed.results, outcome.wall_s
    assert all(r.status == "labeled" for r in results), [r.message for r in results]
    return dt, hash_s, sum(r.queries for r in results), sum(r.frames_fetched for r in results)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--episodes", type=int, default=2)
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--fps", type=float, default=30.0)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bpp_bench_"))
    try:
        t0 = time.perf_counter()
        paths = [tmp / f"ep{i}.mcap" for i in range(args.episodes)]
        n_frames = sum(write_long_episode(p, args.seconds, args.fps) for p in paths)
        size_mb = sum(p.stat().st_size for p in paths) / 1e6
        print(
            f"wrote {args.episodes} episodes, {n_frames} frames, {size_mb:.0f} MB "
            f"in {time.perf_counter() - t0:.1f} s"
        )
        # warm the page cache equally for both
        for p in paths:
            p.read_bytes()
        b_s, b_dec = baseline(paths, 1.0)
        o_s, hash_s, o_q, o_fetch = ours(paths, 1.0)
        n = args.episodes
        print()
        print("| method | wall s | episodes/min | frames decoded | frames per query |")
        print("|---|---|---|---|---|")
        print(
            f"| decode every frame (baseline) | {b_s:.2f} | {n / b_s * 60:.1f} | {b_dec} | "
            f"{b_dec / o_q:.1f} |"
        )
        print(
            f"| bpp-label engine, stub | {o_s:.2f} | {n / o_s * 60:.1f} | 0 JPEG decodes, "
            f"{o_fetch} messages read | {o_fetch / o_q:.2f} |"
        )
        print(f"\nof the engine's {o_s:.2f} s, {hash_s:.2f} s hash the episode bytes (sha256)")
        print(f"speed-up: {b_s / o_s:.1f}x  ({o_q} queries, 2 wrist cameras, previous frame shown)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
