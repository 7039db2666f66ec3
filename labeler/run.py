"""A labeling run as one façade: a `RunPlan` in, a `RunOutcome` out, `report` to say it.

`run` composes the stages every way of labeling shares: the response cache and daily quota
are opened once; with `--rpd` a quota preflight (a dry pass counting the requests to send,
compared with what is left of the day); with `--batch` the batch jobs that fill the cache;
then the executor the plan names (`labeler.executors.EXECUTORS`) labels the episodes.
`bpp-label`, `bpp-label score --compare` and the benchmarks all label through it.

`RunPlan` is defined beside the executor contract (`labeler.executors.base`), because the
executor's job carries the plan whole: a new setting is one field there.
"""

from __future__ import annotations

import asyncio
import dataclasses
import signal
import sys
import time
from dataclasses import dataclass

from labeler.cache import ResponseCache
from labeler.engine import Labeler
from labeler.errors import RunStopped
from labeler.executors import EXECUTORS
from labeler.executors.base import Executed, ExecutorJob, Items, RunPlan
from labeler.guards import connect_cause
from labeler.quota import DailyQuota
from labeler.records import EpisodeResult, LabelConfig
from labeler.report import printable, summary
from labeler.vlm.base import VlmBackend
from labeler.vlm.pricing import Metered, RunCost, Usage

__all__ = ["RunOutcome", "RunPlan", "count_new_requests", "quota_line", "report", "run"]

BAD = ("failed", "conflict", "incomplete")


@dataclass(frozen=True)
class RunOutcome:
    """What the executor did, the run's wall time (s) and the tokens the provider billed."""

    executed: Executed
    wall_s: float
    usage: Usage
    #: `executed.fatal` stopped the batch stage: no episode was labeled.
    batch_stopped: bool = False


def run(plan: RunPlan, items: Items) -> RunOutcome:
    """Label `items` = (episode, root) as `plan` says. Progress lines (the quota preflight,
    the batch stage) go to stderr as they happen; `report` prints the rest.

    Raises `labeler.errors.CacheError` when the response cache cannot be opened (nothing
    was read or sent then).
    """
    cache = ResponseCache(plan.cache_path) if plan.cache_path is not None else None
    quota = None
    try:
        if plan.rpd is not None:
            assert plan.quota_path is not None
            scope = f"{plan.backend.name}/{plan.backend.model}"
            quota = DailyQuota(plan.quota_path, scope, plan.rpd, plan.spread_days)
        return _run(plan, items, cache, quota)
    finally:
        if quota is not None:
            quota.close()
        if cache is not None:
            cache.close()


def _run(
    plan: RunPlan, items: Items, cache: ResponseCache | None, quota: DailyQuota | None
) -> RunOutcome:
    cfg, backend = plan.cfg, plan.backend
    if quota is not None and not plan.batch:
        needed = count_new_requests(cfg, backend, cache, items)
        print(quota_line(needed, quota), file=sys.stdout if cfg.dry_run else sys.stderr)
    cache_only = plan.batch and not cfg.dry_run
    if cache_only:
        from labeler.batch.cache_only import CacheOnlyBackend
        from labeler.batch.flow import run_batch

        assert cache is not None, "a batch run keeps its answers in the cache"
        try:
            batch = run_batch(
                cfg, backend, plan.backend_cfg, cache, items, poll_s=plan.poll_s, quiet=plan.quiet
            )
        except RunStopped as e:
            asyncio.run(backend.aclose())
            return RunOutcome(Executed(fatal=str(e)), 0.0, Usage(0, 0, 0), batch_stopped=True)
        print(batch.line(), file=sys.stderr)
        backend = CacheOnlyBackend(backend)
        quota = None  # the cache-only pass sends nothing; batch jobs have their own limits
    metered = Metered(backend)
    job = ExecutorJob(plan, metered, cache, quota, cache_only=cache_only)
    executor = "local" if cfg.dry_run else plan.executor  # counting needs no cluster
    t0 = time.monotonic()
    executed = EXECUTORS[executor](job, items)
    return RunOutcome(executed, time.monotonic() - t0, metered.usage)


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


def report(plan: RunPlan, outcome: RunOutcome, items: Items, had_errors: bool) -> int:
    """Print what the run did (per-episode problems and the stop on stderr, the summary and
    the cost on stdout) and return the exit status: 0 every episode labeled completely or
    up to date; 1 something failed, is incomplete, or the run stopped (or `had_errors`:
    discovery problems); 128 + signal when interrupted."""
    ex, cfg = outcome.executed, plan.cfg
    if ex.fatal is not None:
        if outcome.batch_stopped:
            print(f"bpp-label: error: batch stopped: {printable(ex.fatal)}", file=sys.stderr)
        else:
            print(f"error: run stopped: {printable(ex.fatal)}", file=sys.stderr)
        return 1
    roots = [root for _, root in items]
    table = summary(ex.results, outcome.wall_s, roots, cfg.dry_run, ex.requests, ex.retries)
    if ex.interrupted is not None:
        return _report_interrupted(ex.interrupted, ex.results, table)
    for r in ex.results:
        if r.status in BAD and r.message:
            kind = "warning" if r.status == "incomplete" else "error"
            print(f"{kind}: {printable(r.message)}", file=sys.stderr)
    print(table)
    if plan.cost is not None:
        print(_cost_line(plan.cost, ex.results, outcome.usage, cfg.dry_run))
    if ex.stopped is not None:  # quota, cache fault, dead server: the rest waits
        cause = connect_cause(plan.backend_cfg.base_url) if ex.server_unreachable else None
        print(
            f"error: stopped early: {printable(ex.stopped)}"
            + (f" ({printable(cause)})" if cause else ""),
            file=sys.stderr,
        )
    bad = had_errors or any(r.status in BAD for r in ex.results)
    return 1 if bad else 0


def _cost_line(
    cost: RunCost, results: tuple[EpisodeResult, ...], usage: Usage, dry_run: bool
) -> str:
    """Estimated tokens and cost (dry run) or what the provider billed (a run)."""
    if dry_run:
        to_send = sum(r.new for r in results)
        images = sum(r.images * r.new // r.queries for r in results if r.queries)
        return cost.dry_run(to_send, images)
    return cost.reported(usage)


def _report_interrupted(signum: int, results: tuple[EpisodeResult, ...], table: str) -> int:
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
    print(table)
    return 128 + signum
