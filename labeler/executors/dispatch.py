"""`bpp-label` runs past one process or one quota: `--executor ray`, `--batch`, `--rpd`.

`run_scaled` takes the parsed flags after `labeler.cli.main` has built the config, the
backend and the episode list, and runs: a quota preflight (a dry pass counting the requests
to send, compared with what is left of the day), then the batch jobs if asked (they fill the
cache), then the engine in this process or as Ray tasks.
"""

from __future__ import annotations

import argparse
import asyncio
import dataclasses
import sys
import time
from pathlib import Path
from typing import Any

from labeler.cache import ResponseCache, default_cache_path
from labeler.engine import LabelConfig, Labeler
from labeler.errors import RunStopped
from labeler.executors.gate import LocalGate
from labeler.quota import DailyQuota
from labeler.report import printable, summary
from labeler.vlm import BackendConfig
from labeler.vlm.base import VlmBackend

Items = list[tuple[Path, Path]]


def _error(msg: str, code: int = 2) -> int:
    print(f"bpp-label: error: {printable(msg)}", file=sys.stderr)
    return code


def count_new_requests(
    cfg: LabelConfig, backend: VlmBackend, cache: ResponseCache | None, items: Items
) -> int:
    """Requests the run will send at least (the dry run's "to send"; no retries counted)."""
    labeler = Labeler(dataclasses.replace(cfg, dry_run=True), backend, cache)
    results = asyncio.run(labeler.run(items))
    return sum(r.new for r in results)


def quota_line(needed: int, quota: DailyQuota) -> str:
    """One line: whether `needed` requests fit today's remaining quota, and what happens."""
    left = quota.remaining()
    head = f"quota: {needed} requests to send, {left} of {quota.limit} left today (UTC)"
    if needed <= left:
        return f"{head}: fits"
    if quota.spread_days:
        days = 1 + -(-(needed - left) // quota.limit)
        return f"{head}: --spread-days waits for the next UTC day(s), ~{days} days in all"
    return (
        f"{head}: the run stops at the quota after ~{left} requests (finished sidecars are "
        "written; run the same command again tomorrow to go on)"
    )


def run_scaled(
    args: argparse.Namespace,
    cfg: LabelConfig,
    backend_cfg: BackendConfig,
    backend: VlmBackend,
    items: Items,
    had_errors: bool,
) -> int:
    if args.spread_days and args.rpd is None:
        return _error("--spread-days needs --rpd N")
    if args.rpd is not None and args.rpd < 1:
        return _error("--rpd must be positive")
    if args.poll_interval <= 0:
        return _error("--poll-interval must be positive")
    if args.batch and args.vlm not in ("gemini", "openai"):
        return _error("--batch needs --vlm gemini or --vlm openai")
    if args.batch and (args.no_cache or not backend.cacheable):
        return _error("--batch keeps its answers in the response cache; drop --no-cache")
    if args.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            return _error("--executor ray needs Ray: pip install 'bpp[scale]'")
    cache_path: Path | None = None
    if not args.no_cache and backend.cacheable:
        cache_path = args.cache or default_cache_path()
    quota = None
    if args.rpd is not None:
        quota = DailyQuota(
            cache_path or args.cache or default_cache_path(),
            f"{backend.name}/{backend.model}",
            args.rpd,
            args.spread_days,
        )
    try:
        return _run(args, cfg, backend_cfg, backend, items, had_errors, cache_path, quota)
    finally:
        if quota is not None:
            quota.close()


def _run(
    args: argparse.Namespace,
    cfg: LabelConfig,
    backend_cfg: BackendConfig,
    backend: VlmBackend,
    items: Items,
    had_errors: bool,
    cache_path: Path | None,
    quota: DailyQuota | None,
) -> int:
    from labeler import cli

    if quota is not None and not args.batch:
        cache = ResponseCache(cache_path) if cache_path is not None else None
        try:
            needed = count_new_requests(cfg, backend, cache, items)
        finally:
            if cache is not None:
                cache.close()
        print(quota_line(needed, quota), file=sys.stderr if not cfg.dry_run else sys.stdout)
    if args.batch and not cfg.dry_run:
        assert cache_path is not None
        from labeler.batch.cache_only import CacheOnlyBackend
        from labeler.batch.flow import run_batch

        cache = ResponseCache(cache_path)
        try:
            report = run_batch(
                cfg, backend, backend_cfg, cache, items, poll_s=args.poll_interval, quiet=args.quiet
            )
        except RunStopped as e:
            return _error(f"batch stopped: {e}", 1)
        finally:
            cache.close()
        print(report.line(), file=sys.stderr)
        backend = CacheOnlyBackend(backend)
        quota = None  # the cache-only pass sends nothing; batch jobs have their own limits
    if args.executor == "ray":
        rc = _run_ray(args, cfg, backend_cfg, backend, items, had_errors, cache_path, quota)
    else:
        gate = LocalGate(cfg.concurrency, cfg.rpm, quota)
        cache = ResponseCache(cache_path) if cache_path is not None else None
        rc = asyncio.run(
            cli._run(
                cfg,
                backend,
                cache,
                items,
                args.quiet,
                had_errors,
                gate=gate,
                base_url=args.base_url,
            )
        )
    return rc


def _run_ray(
    args: argparse.Namespace,
    cfg: LabelConfig,
    backend_cfg: BackendConfig,
    backend: Any,
    items: Items,
    had_errors: bool,
    cache_path: Path | None,
    quota: DailyQuota | None,
) -> int:
    from labeler.executors.ray_exec import RayRunSpec, run_ray

    if cfg.dry_run:  # counting needs no cluster
        cache = ResponseCache(cache_path) if cache_path is not None else None
        from labeler import cli

        return asyncio.run(cli._run(cfg, backend, cache, items, True, had_errors))
    spec = RayRunSpec(cfg, args.vlm, backend_cfg, cache_path, cache_only=args.batch)
    t0 = time.monotonic()
    try:
        out = run_ray(
            spec,
            items,
            address=args.ray_address,
            rpd=quota.limit if quota is not None else None,
            quota_path=quota.path if quota is not None else None,
            quota_scope=quota.scope if quota is not None else "",
            spread_days=args.spread_days,
        )
    except RunStopped as e:
        print(f"error: run stopped: {e}", file=sys.stderr)
        return 1
    finally:
        asyncio.run(backend.aclose())
    wall = time.monotonic() - t0
    for r in out.results:
        if r.status in ("failed", "conflict", "incomplete") and r.message:
            kind = "warning" if r.status == "incomplete" else "error"
            print(f"{kind}: {printable(r.message)}", file=sys.stderr)
    print(summary(out.results, wall, [root for _, root in items], False, out.requests, out.retries))
    if out.stopped is not None:
        print(f"error: stopped early: {out.stopped}", file=sys.stderr)
    bad = had_errors or any(r.status in ("failed", "conflict", "incomplete") for r in out.results)
    return 1 if bad else 0
