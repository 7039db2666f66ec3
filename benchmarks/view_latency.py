"""Review app latency: server-side time from a slider move to the frames being sent.

Writes a 90 s episode with 3 cameras at 30 Hz (640x480 JPEG) and a 1 Hz sidecar, starts
the real server and app on 127.0.0.1, connects one WebSocket client (which reads and
discards everything it is sent), and moves that client's slider: each sample runs the
slider callback's work (frame lookup, fetch, the image, plot and query updates, flush to
the client's socket buffer) and is timed from the call to the flush.

Variants, in the same process and on the same file:
- `passthrough+cache` (the app): recorded JPEG bytes sent as they are, 900-frame LRU;
- `passthrough, no cache`: the same without the cache;
- `decode+re-encode, no cache` (baseline): every frame decoded and re-encoded (q90).

Patterns: `scrub` jumps to uniformly random times; `play` steps 1/30 s forward.

    python benchmarks/view_latency.py [--seconds 90] [--fps 30] [--size 640x480] [--n 300]
"""

from __future__ import annotations

import argparse
import itertools
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas import messages as M
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.sidecar import (
    EpisodeRef,
    Keyframe,
    LabelerInfo,
    Query,
    Review,
    Sidecar,
    TaskRef,
    save,
    sidecar_path,
)
from data_schemas.tasks import get_task
from data_schemas.writer import McapEpisodeWriter
from tests.support.viewer_clients import ViewerClient
from viewer.app import ClientView, ReviewApp
from viewer.catalog import Catalog
from viewer.frames import EpisodePool, to_jpeg
from viewer.security import start_server

NS = 1_000_000_000
TASK = "drawer_search"
CAMS = (
    "/cam_left_wrist/image/compressed",
    "/cam_right_wrist/image/compressed",
    "/cam_top/image/compressed",
)


def write_episode(path: Path, seconds: float, fps: float, size: tuple[int, int]) -> int:
    """A long episode; 300 distinct JPEGs per camera reused cyclically (encoding 8,100
    frames would dominate the run). Returns the number of camera frames written."""
    rng = np.random.default_rng(0)
    w, h = size
    pools = []
    for _ in CAMS:
        base = cv2.resize(
            (rng.random((h // 24, w // 24, 3)) * 255).astype(np.uint8),
            (w, h),
            interpolation=cv2.INTER_CUBIC,
        )
        pools.append([encode_jpeg(np.roll(base, i * 5, axis=1), 85) for i in range(300)])
    frames = 0
    with McapEpisodeWriter(path) as wr:
        n = int(seconds * fps)
        for i in range(n + 1):
            t = round(i / fps * NS)
            for ci, cam in enumerate(CAMS):
                jpg = pools[ci][i % len(pools[ci])]
                wr.write(cam, M.COMPRESSED_IMAGE, t, M.compressed_image(t, jpg))
                frames += 1
        for j in range(int(seconds * 50) + 1):
            tj = round(j / 50 * NS)
            wr.write("/action", M.JOINT_STATE, tj, M.joint_state(tj, ["j0"], [j / 1000]))
    return frames


def write_sidecar(ep: Path, seconds: float) -> None:
    end = round(seconds * NS)
    answers = ["yes" if (k // 15) % 2 else "no" for k in range(int(seconds) + 1)]
    queries = tuple(
        Query(t_ns=k * NS, answer=a, raw=a.upper(), latency_ms=800.0)  # type: ignore[arg-type]
        for k, a in enumerate(answers)
    )
    kfs = tuple(
        Keyframe(t_ns=q.t_ns, step=q.t_ns * 50 // NS, source="vlm")
        for p, q in itertools.pairwise(queries)
        if q.answer == "yes" and p.answer == "no"
    )
    sc = Sidecar(
        EpisodeRef("ep.mcap", "0" * 64, 0, end),
        TaskRef(TASK, "1" * 64),
        LabelerInfo("stub", "stub", 1.0, CAMS[:2]),
        queries,
        kfs,
        True,
        Review(),
    )
    save(sidecar_path(ep, TASK), sc, None)


def run_variant(root: Path, pool: EpisodePool, times: list[float]) -> list[float]:
    server, _ = start_server("127.0.0.1", 0)
    app = ReviewApp(server, Catalog([root], TASK), get_task(TASK), pool=pool)
    client = ViewerClient(server.get_port())
    try:
        deadline = time.monotonic() + 60
        while not app.views and time.monotonic() < deadline:
            time.sleep(0.05)
        view: ClientView = next(iter(app.views.values()))
        time.sleep(1.0)  # let the initial GUI go out
        view.latencies_ms.clear()
        for t in times:
            view.request_seek(t)
        return list(view.latencies_ms)
    finally:
        client.close()
        app.stop()
        server.stop()


def reencode(frame: ImageFrame) -> bytes:
    return encode_jpeg(frame.rgb(), 90)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=90.0)
    ap.add_argument("--fps", type=float, default=30.0)
    ap.add_argument("--size", default="640x480")
    ap.add_argument("--n", type=int, default=300, help="slider moves per variant and pattern")
    args = ap.parse_args()
    size = tuple(int(x) for x in args.size.split("x"))
    tmp = Path(tempfile.mkdtemp(prefix="bpp_view_bench_"))
    try:
        root = tmp / "eps"
        t0 = time.perf_counter()
        n_frames = write_episode(root / "ep.mcap", args.seconds, args.fps, (size[0], size[1]))
        write_sidecar(root / "ep.mcap", args.seconds)
        mb = (root / "ep.mcap").stat().st_size / 1e6
        print(
            f"episode: {args.seconds:.0f} s, {len(CAMS)} cameras x {args.fps:.0f} Hz "
            f"{args.size} JPEG, {n_frames} frames, {mb:.0f} MB "
            f"(written in {time.perf_counter() - t0:.1f} s)"
        )
        rng = np.random.default_rng(1)
        patterns = {
            "scrub": [float(x) for x in rng.uniform(0, args.seconds, args.n)],
            "play": [round(10 + i / args.fps, 4) for i in range(args.n)],
        }
        variants: dict[str, Callable[[], EpisodePool]] = {
            "decode+re-encode, no cache (baseline)": lambda: EpisodePool(
                cache_frames=0, to_bytes=reencode
            ),
            "passthrough, no cache": lambda: EpisodePool(cache_frames=0, to_bytes=to_jpeg),
            "passthrough+cache (app)": lambda: EpisodePool(),
        }
        rows = []
        for pattern, times in patterns.items():
            base_p95 = None
            for name, make in variants.items():
                lat = np.array(run_variant(root, make(), times))
                p50, p95 = np.percentile(lat, 50), np.percentile(lat, 95)
                base_p95 = base_p95 or p95
                rows.append((pattern, name, len(lat), p50, p95, base_p95 / p95))
        print()
        print("| pattern | variant | moves | p50 ms | p95 ms | p95 speed-up vs baseline |")
        print("|---|---|---:|---:|---:|---:|")
        for pattern, name, n, p50, p95, ratio in rows:
            print(f"| {pattern} | {name} | {n} | {p50:.1f} | {p95:.1f} | {ratio:.2f}x |")
        goal = max(r[4] for r in rows if r[1].endswith("(app)"))
        print(
            f"\ngoal p95 < 100 ms: worst app p95 {goal:.1f} ms -> "
            f"{'met' if goal < 100 else 'NOT met'}"
        )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
