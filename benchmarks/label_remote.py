"""Remote-VLM efficiency: wall time of the real engine + SDK against a fake server.

A fake OpenAI-compatible (or Gemini) server on 127.0.0.1 answers every request after L
seconds. For Q queries at concurrency C the ideal wall time is Q*L/C; efficiency is
ideal / measured (goal >= 0.9 at C = 16). The C = 1 row is the sequential baseline, measured
in the same process.

    python benchmarks/label_remote.py [--latency 0.25] [--backend openai|gemini]
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.tasks import Task
from labeler.records import LabelConfig
from labeler.run import RunPlan, run
from labeler.vlm import make_backend
from labeler.vlm.base import BackendConfig
from tests.episode_factory import EpisodeSpec, write_episode
from tests.support.vlm_servers import FakeGeminiServer, FakeOpenAIServer

RATE_HZ = 4.0  # many queries per small episode
EPISODE_S = 19.75  # 80 queries per episode at 4 Hz


def run_once(paths: list[Path], backend: str, url: str, conc: int, tmp: Path) -> tuple[float, int]:
    task = Task(name="bench", prompt="Is a drawer open?", rate_hz=RATE_HZ)
    backend_cfg = BackendConfig(model="fake-vl", base_url=url, api_key="k")
    b = make_backend(backend, backend_cfg)
    cache = tmp / f"cache_{backend}_{conc}_{time.monotonic_ns()}.sqlite"
    cfg = LabelConfig(
        task=task,
        rate_hz=RATE_HZ,
        concurrency=conc,
        force=True,
        out_dir=tmp / "out",
        episode_window=max(4, conc // 4),
    )
    plan = RunPlan(cfg, backend, backend_cfg, b, cache_path=cache, quiet=True)
    outcome = run(plan, [(p, p.parent) for p in paths])
    results = outcome.executed.results
    assert all(r.status == "labeled" for r in results), [r.message for r in results]
    return outcome.wall_s, sum(r.queries for r in results)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--latency", type=float, default=0.25, help="server latency L, s")
    ap.add_argument("--backend", choices=["openai", "gemini"], default="openai")
    ap.add_argument("--concurrency", type=int, nargs="+", default=[1, 4, 16, 64])
    ap.add_argument("--target-s", type=float, default=5.0, help="ideal seconds per row")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bpp_remote_"))
    server_cls = FakeOpenAIServer if args.backend == "openai" else FakeGeminiServer
    try:
        per_ep = int(EPISODE_S * RATE_HZ) + 1
        need = max(1, round(max(args.concurrency) * args.target_s / args.latency / per_ep))
        # distinct pixels per episode (seed): no two queries are the same request
        specs = [
            EpisodeSpec(
                duration_s=EPISODE_S, camera_hz=RATE_HZ, state_hz=10.0, signal=None, size=64, seed=i
            )
            for i in range(need)
        ]
        paths = [write_episode(tmp / f"ep{i}.mcap", "mcap", sp) for i, sp in enumerate(specs)]
        print(
            f"{args.backend} backend, server latency L = {args.latency} s, "
            f"{per_ep} queries per episode"
        )
        print()
        print(
            "| C | Q | requests | ideal Q*L/C s | wall s | efficiency | queries/s | max in flight |"
        )
        print("|---|---|---|---|---|---|---|---|")
        with server_cls(latency_s=args.latency, record_images=False) as srv:
            for c in args.concurrency:
                n_eps = max(1, round(c * args.target_s / args.latency / per_ep))
                srv.reset_counters()
                wall, q = run_once(paths[:n_eps], args.backend, srv.url, c, tmp)
                ideal = q * args.latency / c
                print(
                    f"| {c} | {q} | {srv.request_count} | {ideal:.2f} | {wall:.2f} | "
                    f"{ideal / wall:.3f} | "
                    f"{q / wall:.1f} | {srv.max_in_flight} |"
                )
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
