"""`bpp-label`: label episodes with VLM keyframes and write sidecars.

Exit status: 0 every episode labeled completely (or up to date); 1 some episode failed, is
incomplete or conflicted (the others are still written), or the run was stopped; 2 usage error;
130/143 interrupted by SIGINT/SIGTERM (one line and the summary of what was done; what was
answered is written, and the same command goes on from there).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from types import FrameType

from data_schemas.errors import BppError
from data_schemas.placement import shared_sidecars
from data_schemas.readers import find_episodes
from data_schemas.tasks import get_task
from labeler.cache import ResponseCache, default_cache_path
from labeler.engine import EpisodeResult, LabelConfig, Labeler
from labeler.errors import RunStopped
from labeler.executors.gate import Gate
from labeler.guards import check_flags, connect_cause, dangling_episode_links, finite
from labeler.report import printable, summary
from labeler.vlm import BackendConfig, api_key_from_env, backend_names, make_backend
from labeler.vlm.pricing import EFFORTS, MEDIA_RESOLUTIONS, Metered, RunCost, Usage


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bpp-label",
        epilog="Subcommands: bpp-label export ... (keyframes into LeRobot/MCAP copies), "
        "bpp-label score ... (detector keyframes against reviewed labels).",
        description="Query a VLM at a fixed rate over recorded episodes and write keyframe "
        "sidecars (<episode>.<task>.keyframes.json).",
    )
    p.add_argument(
        "paths",
        nargs="+",
        type=Path,
        metavar="PATH",
        help="episodes (*.mcap, *.bag, ROS 2 bag folders, ALOHA *.hdf5, LeRobot datasets) "
        "or folders to search",
    )
    p.add_argument("--task", default="", help="built-in task name (or the name in --task-file)")
    p.add_argument("--task-file", type=Path, help="custom task as TOML ([task] table)")
    p.add_argument(
        "--vlm",
        default="stub",
        help=f"backend: {' | '.join(backend_names())} "
        "(default: stub, which answers from sim ground truth)",
    )
    p.add_argument("--model", default="", help="model name (backend default when omitted)")
    p.add_argument("--base-url", help="server URL (OpenAI-compatible servers, Gemini proxies)")
    p.add_argument(
        "--camera",
        action="append",
        default=[],
        metavar="TOPIC",
        help="image topic to show the VLM (repeatable; default: the task's cameras, "
        "wrist cameras for most tasks)",
    )
    p.add_argument("--rate", type=float, metavar="HZ", help="query rate (default: the task's)")
    p.add_argument(
        "--concurrency",
        type=int,
        default=8,
        metavar="N",
        help="requests in flight at once, over all episodes (default 8)",
    )
    p.add_argument("--rpm", type=float, metavar="N", help="at most N requests per minute")
    p.add_argument(
        "--rpd",
        type=int,
        metavar="N",
        help="at most N requests per UTC day, counted across runs in the cache file; the run "
        "says up front when it will not fit and stops at the quota, resumable",
    )
    p.add_argument(
        "--spread-days",
        action="store_true",
        help="with --rpd: at the quota, wait for the next UTC day and go on instead of stopping",
    )
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        default="local",
        help="local: this process (default); ray: episodes as Ray tasks over a cluster, "
        "one global request budget (pip install 'bpp[scale]')",
    )
    p.add_argument(
        "--ray-address",
        metavar="ADDR",
        help="Ray cluster to join (e.g. auto or ray://host:10001); default: a local one",
    )
    p.add_argument(
        "--batch",
        action="store_true",
        help="gemini/openai: send uncached queries as batch jobs (cheaper, slower), resume "
        "them on re-runs, then write sidecars from the cache",
    )
    p.add_argument(
        "--poll-interval",
        type=float,
        default=30.0,
        metavar="S",
        help="--batch: seconds between job status checks (default 30)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=60.0,
        metavar="S",
        help="per-request timeout, seconds (default 60)",
    )
    p.add_argument(
        "--retries",
        type=int,
        default=5,
        metavar="N",
        help="retries per request on 408/429/5xx/timeouts/connection errors (default 5)",
    )
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="write sidecars under DIR, mirroring relative paths (read-only datasets)",
    )
    p.add_argument(
        "--force",
        action="store_true",
        help="relabel everything, even up-to-date and human-reviewed episodes",
    )
    p.add_argument(
        "--cache",
        type=Path,
        metavar="PATH",
        help=f"response cache (SQLite; default {default_cache_path()})",
    )
    p.add_argument("--no-cache", action="store_true", help="do not read or write the cache")
    p.add_argument(
        "--dry-run",
        action="store_true",
        help="count queries, images and estimated tokens; send and write nothing",
    )
    p.add_argument(
        "--max-image-side",
        type=int,
        metavar="PX",
        help="shrink images larger than PX before sending (default: send as recorded)",
    )
    p.add_argument(
        "--media-resolution",
        choices=MEDIA_RESOLUTIONS,
        help="image detail the model reads (gemini media_resolution: 280/560/1120 tokens an "
        "image on Gemini 3; openai detail: low/auto/high); default: the provider's",
    )
    p.add_argument(
        "--reasoning-effort",
        choices=EFFORTS,
        help="thinking (gemini 3 thinking_level, 2.5 thinking_budget; openai "
        "reasoning_effort); billed as output; default: the model's",
    )
    p.add_argument(
        "--price-in",
        type=float,
        metavar="USD",
        help="price per million input tokens for the cost estimate (default: the built-in "
        "table in labeler/vlm/pricing.py)",
    )
    p.add_argument(
        "--price-out",
        type=float,
        metavar="USD",
        help="price per million output (and thinking) tokens for the cost estimate",
    )
    p.add_argument(
        "--stub-fpr",
        type=float,
        default=0.0,
        metavar="P",
        help="stub: probability of YES when the truth is NO",
    )
    p.add_argument(
        "--stub-fnr",
        type=float,
        default=0.0,
        metavar="P",
        help="stub: probability of NO when the truth is YES",
    )
    p.add_argument(
        "--stub-latency", type=float, default=0.0, metavar="S", help="stub: seconds per answer"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of the stub's noise and of retry jitter"
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    return p


def _usage_error(msg: str) -> int:
    print(f"bpp-label: error: {printable(msg)}", file=sys.stderr)
    return 2


class _Terminated(BaseException):
    """SIGTERM arrived outside the labeling loop (which handles it itself)."""


def _on_sigterm(_signum: int, _frame: FrameType | None) -> None:
    raise _Terminated


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM raises `_Terminated` (instead of a silent death) while the CLI runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _cost_flags(args: argparse.Namespace) -> str | None:
    """The cost flags' problem, if any (batch jobs build their own requests)."""
    for name, v in (("--price-in", args.price_in), ("--price-out", args.price_out)):
        if v is not None and not (finite(v) and v >= 0):
            return f"{name} {v}: must be a non-negative price in USD per million tokens"
    if args.batch and (args.media_resolution or args.reasoning_effort):
        return (
            "--media-resolution and --reasoning-effort are not applied to --batch jobs yet; "
            "drop them or label without --batch"
        )
    return None


def _cost_report(
    cost: RunCost, results: Sequence[EpisodeResult], backend: object, dry_run: bool
) -> str:
    """Estimated tokens and cost (dry run) or what the provider billed (a run)."""
    if dry_run:
        to_send = sum(r.new for r in results)
        images = sum(r.images * r.new // r.queries for r in results if r.queries)
        return cost.dry_run(to_send, images)
    return cost.reported(backend.usage if isinstance(backend, Metered) else Usage(0, 0, 0))


#: `bpp-label SUBCOMMAND ...`: other jobs on labeled episodes, each a module with `main(argv)`.
SUBCOMMANDS: dict[str, str] = {
    "export": "labeler.export_cli",
    "score": "labeler.score_cli",
}


def main(argv: Sequence[str] | None = None) -> int:
    try:
        with _sigterm_raises():
            return _main(argv)
    except BrokenPipeError:  # `bpp-label ... | head`: the reader left; say nothing more
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (KeyboardInterrupt, _Terminated) as e:
        sig = signal.SIGTERM if isinstance(e, _Terminated) else signal.SIGINT
        print(
            f"bpp-label: interrupted by {sig.name}; finished sidecars and cached answers are "
            "kept; run the same command again to go on",
            file=sys.stderr,
        )
        return 128 + sig


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        import importlib

        module = importlib.import_module(SUBCOMMANDS[argv[0]])
        return int(module.main(argv[1:]))
    args = build_parser().parse_args(argv)
    logging.basicConfig(
        level=logging.DEBUG if args.verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    for noisy in ("httpx", "httpcore", "openai", "google_genai"):
        if not args.verbose:
            logging.getLogger(noisy).setLevel(logging.WARNING)
    if not args.task and not args.task_file:
        return _usage_error("--task is required (or --task-file)")
    try:
        task = get_task(args.task, args.task_file)
    except BppError as e:
        return _usage_error(str(e))
    problem = check_flags(args)
    if problem is not None:
        return _usage_error(problem)
    args.camera = list(dict.fromkeys(args.camera))  # a camera named twice is shown once
    cfg_b = BackendConfig(
        model=args.model,
        base_url=args.base_url,
        api_key=api_key_from_env(args.vlm),
        stub_fpr=args.stub_fpr,
        stub_fnr=args.stub_fnr,
        stub_latency_s=args.stub_latency,
        seed=args.seed,
        stub_signal=task.signal,
        max_image_side=args.max_image_side,
        media_resolution=args.media_resolution,
        reasoning_effort=args.reasoning_effort,
    )
    problem = _cost_flags(args)
    if problem is not None:
        return _usage_error(problem)
    try:
        backend = make_backend(args.vlm, cfg_b)
    except (KeyError, ValueError, BppError) as e:
        return _usage_error(str(e).strip("'\""))
    found = find_episodes(args.paths)  # a folder that cannot be searched is one line
    # Two episodes never share a sidecar (same-named roots under --out): one line each.
    items, clashes = shared_sidecars(found.episodes, task.name, args.out)
    errors: list[str] = [*found.problems, *clashes]
    errors += [msg for p in args.paths for msg in dangling_episode_links(p)]
    for msg in errors:
        print(f"error: {printable(msg)}", file=sys.stderr)
    if not items:
        print("bpp-label: no episodes found", file=sys.stderr)
        return 1
    cfg = LabelConfig(
        task=task,
        rate_hz=args.rate or task.rate_hz,
        cameras=tuple(args.camera),
        concurrency=args.concurrency,
        rpm=args.rpm,
        timeout_s=args.timeout,
        retries=args.retries,
        out_dir=args.out,
        force=args.force,
        dry_run=args.dry_run,
        max_image_side=args.max_image_side,
        seed=args.seed,
        episode_window=max(4, args.concurrency // 4),
    )
    cache = None
    if not args.no_cache and backend.cacheable:
        try:  # checked (read and write) before anything is sent
            cache = ResponseCache(args.cache or default_cache_path())
        except BppError as e:
            return _usage_error(str(e))
    if args.executor != "local" or args.batch or args.rpd is not None or args.spread_days:
        from labeler.executors.dispatch import run_scaled

        if cache is not None:
            cache.close()  # the scaled paths open their own
        return run_scaled(args, cfg, cfg_b, backend, items, bool(errors))
    cost = RunCost(
        args.vlm,
        backend.model,
        args.media_resolution,
        args.reasoning_effort,
        task.full_prompt,
        price_in=args.price_in,
        price_out=args.price_out,
    )
    return asyncio.run(
        _run(
            cfg,
            Metered(backend),
            cache,
            items,
            args.quiet,
            bool(errors),
            base_url=args.base_url,
            cost=cost,
        )
    )


async def _run(
    cfg: LabelConfig,
    backend: object,
    cache: ResponseCache | None,
    items: list[tuple[Path, Path]],
    quiet: bool,
    had_errors: bool,
    gate: Gate | None = None,
    base_url: str | None = None,
    cost: RunCost | None = None,
) -> int:
    from tqdm import tqdm

    bar = tqdm(
        total=0,
        unit="query",
        disable=quiet or not sys.stderr.isatty(),
        file=sys.stderr,
        dynamic_ncols=True,
        desc=f"{cfg.task.name}",
    )

    def planned(n: int) -> None:
        bar.total = (bar.total or 0) + n
        bar.refresh()

    labeler = Labeler(cfg, backend, cache, on_query=bar.update, on_planned=planned, gate=gate)  # type: ignore[arg-type]
    t0 = time.monotonic()
    stopped: str | None = None
    results: list[EpisodeResult] = []
    got: list[int] = []  # the signal that interrupted the run
    with _signals_stop(labeler, got):
        try:
            results = await labeler.run(items)
        except RunStopped as e:
            stopped = str(e)
        except asyncio.CancelledError:  # a second signal: stop at once
            if not got:
                raise
        finally:
            bar.close()
            await backend.aclose()  # type: ignore[attr-defined]
            if cache is not None:
                cache.close()
    wall = time.monotonic() - t0
    if stopped is not None:
        print(f"error: run stopped: {printable(stopped)}", file=sys.stderr)
        return 1
    if got:
        return _report_interrupted(got[0], results, cfg, labeler, wall, items)
    for r in results:
        if r.status in ("failed", "conflict", "incomplete") and r.message:
            print(
                f"{'error' if r.status != 'incomplete' else 'warning'}: {printable(r.message)}",
                file=sys.stderr,
            )
    print(
        summary(
            results,
            wall,
            [root for _, root in items],
            cfg.dry_run,
            labeler.stats.requests,
            labeler.stats.retries,
        )
    )
    if cost is not None:
        print(_cost_report(cost, results, backend, cfg.dry_run))
    if labeler.stopped is not None:  # quota, cache fault, dead server: the rest waits
        cause = connect_cause(base_url) if labeler.server_unreachable else None
        print(
            f"error: stopped early: {printable(labeler.stopped)}"
            + (f" ({printable(cause)})" if cause else ""),
            file=sys.stderr,
        )
    bad = had_errors or any(r.status in ("failed", "conflict", "incomplete") for r in results)
    return 1 if bad else 0


@contextlib.contextmanager
def _signals_stop(labeler: Labeler, got: list[int]) -> Iterator[None]:
    """SIGINT/SIGTERM stop `labeler` (nothing more is sent, what was answered is written);
    a second one cancels the run at once. The signal number is appended to `got`."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()

    def on_signal(signum: int) -> None:
        if not got:
            got.append(signum)
            labeler.stop(f"interrupted by {signal.Signals(signum).name}", interrupted=True)
        elif task is not None:
            task.cancel()

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, on_signal, sig)
            installed.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
            pass
    try:
        yield
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        if signal.SIGTERM in installed:
            signal.signal(signal.SIGTERM, _on_sigterm)


def _report_interrupted(
    signum: int,
    results: list[EpisodeResult],
    cfg: LabelConfig,
    labeler: Labeler,
    wall: float,
    items: list[tuple[Path, Path]],
) -> int:
    """One line saying what was done and how to go on, then the summary; 128 + signal."""
    name = signal.Signals(signum).name
    if not results:  # cancelled by a second signal: no per-episode results
        print(
            f"bpp-label: interrupted by {name} twice: stopped at once; finished sidecars and "
            "cached answers are kept; run the same command again to go on",
            file=sys.stderr,
        )
        return 128 + signum
    done = sum(r.status == "labeled" for r in results)
    partial = sum(r.status == "incomplete" for r in results)
    left = len(results) - done - partial
    print(
        f"bpp-label: interrupted by {name}: stopped sending; {done} episodes labeled, "
        f"{partial} partly (answers kept), {left} not labeled; run the same command again "
        "to go on",
        file=sys.stderr,
    )
    print(
        summary(
            results,
            wall,
            [root for _, root in items],
            cfg.dry_run,
            labeler.stats.requests,
            labeler.stats.retries,
        )
    )
    return 128 + signum


if __name__ == "__main__":
    sys.exit(main())
