"""Labeling past one process: Ray workers on the stub, and request accounting of the three
ways (concurrency, Ray, batch) against fake servers on 127.0.0.1.

Part 1, episodes per minute: N episodes (320 px JPEG cameras at 15 Hz) labeled with the stub
at `--rate` Hz with `--max-image-side 160`, so each query decodes and re-encodes its frames
(CPU-bound, as with real data). Baseline: the single-process engine; then Ray with 1 and 2
worker CPUs (a fresh local cluster each; cluster start-up is excluded, task scheduling and
per-task engine set-up are included).

Part 2, requests sent vs queries: the same episodes through a fake OpenAI-compatible server
live (local, concurrency 8), live on Ray (2 workers, one global budget of 8), and as a
`/v1/batches` job (HTTP calls = upload + create + polls + downloads).

    python benchmarks/label_scale.py [--episodes 6] [--seconds 60] [--rate 3]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.text_table import text_table
from labeler.cli import main as bpp_label
from tests.episode_factory import EpisodeSpec, episode_path, write_episode
from tests.support.batch_servers import FakeOpenAIBatchServer
from tests.support.vlm_servers import FakeOpenAIServer


def _write(folder: Path, n: int, seconds: float) -> None:
    folder.mkdir(parents=True)
    for i in range(n):
        spec = EpisodeSpec(duration_s=seconds, camera_hz=15.0, size=320, camera_offset_s=0.007 * i)
        write_episode(episode_path(folder, f"ep{i:02d}", "mcap"), "mcap", spec)


def _label(argv: list[str]) -> tuple[int, float, str]:
    out = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(io.StringIO()):
        rc = bpp_label(argv)
    return rc, time.perf_counter() - t0, out.getvalue()


def episodes_per_minute(folder: Path, work: Path, n: int, rate: float) -> None:
    import ray

    base = [str(folder), "--task", "drawer_search", "--rate", str(rate)]
    base += ["--max-image-side", "160", "-q"]
    rows: list[tuple[object, ...]] = []
    rc, wall, _ = _label([*base, "--out", str(work / "local")])
    assert rc == 0, "local run failed"
    baseline = n / wall * 60
    rows.append(("local engine (1 process)", f"{wall:.2f}", f"{baseline:.1f}", "1.00"))
    for cpus in (1, 2):
        ray.init(num_cpus=cpus, include_dashboard=False, log_to_driver=False)
        try:
            # Warm-up: start the workers and import the labeler in them (not timed).
            _label([*base, "--executor", "ray", "--out", str(work / f"warm{cpus}")])
            rc, wall, _ = _label([*base, "--executor", "ray", "--out", str(work / f"ray{cpus}")])
        finally:
            ray.shutdown()
        assert rc == 0, f"ray run with {cpus} workers failed"
        epm = n / wall * 60
        rows.append(
            (f"ray, {cpus} worker(s)", f"{wall:.2f}", f"{epm:.1f}", f"{epm / baseline:.2f}")
        )
    print(f"\nepisodes per minute, stub, {n} episodes, decode+resize per query")
    print(text_table(("executor", "wall s", "episodes/min", "vs local"), rows, left=0))


def request_accounting(folder: Path, work: Path) -> None:
    import ray

    common = ["--task", "drawer_search", "--vlm", "openai", "--model", "fake-vl", "-q"]
    rows: list[tuple[object, ...]] = []

    def queries(out: str) -> int:
        line = next(x for x in out.splitlines() if x.startswith("queries:"))
        new, cached = line.split()[1], line.split()[3]
        return int(new) + int(cached)

    with FakeOpenAIServer(latency_s=0.02, record_images=False) as srv:
        argv = [str(folder), *common, "--base-url", srv.url, "--concurrency", "8"]
        _, wall, out = _label(
            [*argv, "--cache", str(work / "live.sqlite"), "--out", str(work / "l")]
        )
        q = queries(out)
        rows.append(("concurrency 8", q, srv.request_count, srv.request_count, f"{wall:.2f}"))
        srv.reset_counters()
        ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False)
        try:
            _, wall, out = _label(
                [
                    *argv,
                    "--executor",
                    "ray",
                    "--cache",
                    str(work / "ray.sqlite"),
                    "--out",
                    str(work / "r"),
                ]
            )
        finally:
            ray.shutdown()
        rows.append(
            ("ray, 2 workers", queries(out), srv.request_count, srv.request_count, f"{wall:.2f}")
        )
    with FakeOpenAIBatchServer(polls_to_end=3) as bsrv:
        argv = [str(folder), *common, "--base-url", bsrv.url, "--batch", "--poll-interval", "0.2"]
        _, wall, out = _label(
            [*argv, "--cache", str(work / "batch.sqlite"), "--out", str(work / "b")]
        )
        rows.append(
            (
                "batch (/v1/batches)",
                queries(out),
                bsrv.requests_received,
                bsrv.http_calls,
                f"{wall:.2f}",
            )
        )
    print("\nrequest accounting (fake OpenAI-compatible server, 20 ms latency)")
    print(text_table(("way", "queries", "billed requests", "HTTP calls", "wall s"), rows, left=0))
    print("(identical frames in two episodes are one request: the cache key is the content)")


def run(episodes: int, seconds: float, rate: float) -> None:
    tmp = Path(tempfile.mkdtemp(prefix="bpp-scale-"))
    try:
        folder = tmp / "eps"
        _write(folder, episodes, seconds)
        episodes_per_minute(folder, tmp, episodes, rate)
        request_accounting(folder, tmp)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=6)
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=3.0)
    a = ap.parse_args()
    run(a.episodes, a.seconds, a.rate)
