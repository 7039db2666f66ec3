"""The labeling engine: episodes in, sidecars out, as one asyncio pipeline.

Every VLM request of every episode shares one in-flight limit (`concurrency`) and one
requests-per-minute limiter. Episodes are prepared (hashed, indexed, frames fetched) in
worker threads, a bounded window of them at a time, so decoding overlaps with requests and
memory stays flat. Each query is answered from the response cache when possible; otherwise
it is sent with retries (capped full-jitter backoff, Retry-After honoured, 400 never
retried) and re-asked strictly when the reply cannot be parsed. Failures stay inside their
episode, except an authentication error, which stops the run.
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import random
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from data_schemas import sidecar as sc
from data_schemas.errors import BppError, SidecarConflict, SidecarError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import open_episode
from data_schemas.tasks import Task
from labeler.cache import CachedReply, ResponseCache, request_key
from labeler.executors.gate import Gate, LocalGate
from labeler.limits import backoff_s
from labeler.parse import parse_answer
from labeler.plan import EpisodePlan, plan_episode
from labeler.quota import QuotaExhausted, daily_quota_reason
from labeler.schedule import rising_edges
from labeler.vlm.base import (
    AuthError,
    RequestRejected,
    RetryableError,
    VlmBackend,
    VlmReply,
    VlmRequest,
)

log = logging.getLogger("bpp.labeler")

Status = Literal["labeled", "incomplete", "skipped", "failed", "conflict"]
#: Tokens an image of <= 384 px per side costs on Gemini-class models (PERF_NOTES.md).
TOKENS_PER_IMAGE = 258


@dataclass(frozen=True)
class LabelConfig:
    """Run settings (the `bpp-label` flags, resolved)."""

    task: Task
    rate_hz: float
    cameras: tuple[str, ...] = ()
    concurrency: int = 8
    rpm: float | None = None
    timeout_s: float = 60.0
    retries: int = 5
    out_dir: Path | None = None
    force: bool = False
    dry_run: bool = False
    max_image_side: int | None = None
    #: How long a query keeps retrying 429 (rate limited) replies before giving up, s.
    patience_s: float = 300.0
    #: Re-asks with a stricter instruction after an unparseable reply.
    reasks: int = 2
    #: Episodes prepared or in flight at once (bounds memory).
    episode_window: int = 4
    seed: int = 0


@dataclass
class EpisodeResult:
    """What happened to one episode; `message` is one line for the user."""

    path: Path
    status: Status
    message: str = ""
    queries: int = 0
    new: int = 0
    cached: int = 0
    unknown: int = 0
    keyframes: int = 0
    tokens: int = 0
    images: int = 0
    frames_fetched: int = 0
    est_tokens: int = 0


class RunStopped(BppError):
    """The run cannot go on (bad credentials); finished sidecars are kept."""


class _QueryFailed(Exception):
    pass


@dataclass
class RunStats:
    requests: int = 0
    retries: int = 0
    started: float = field(default_factory=time.monotonic)


def _episode_key(path: Path, sha: str) -> str:
    """Identifies one episode within a run (identical files at two paths stay apart)."""
    return f"{sha}:{path}"


class Labeler:
    """Labels episodes with one backend. Use `await run(items)`; see `LabelConfig`."""

    def __init__(
        self,
        cfg: LabelConfig,
        backend: VlmBackend,
        cache: ResponseCache | None,
        on_query: Callable[[int], None] | None = None,
        on_planned: Callable[[int], None] | None = None,
        gate: Gate | None = None,
    ) -> None:
        self.cfg = cfg
        self.backend = backend
        self.cache = cache if backend.cacheable else None
        self.stats = RunStats()
        self._params = backend.params()
        # Request slots: in flight, per minute, per day (a Ray run shares one across workers).
        self._gate = gate if gate is not None else LocalGate(cfg.concurrency, cfg.rpm)
        #: Why the run stopped early (the daily quota), else None; later episodes are not begun.
        self.stopped: str | None = None
        self._window = asyncio.Semaphore(max(1, cfg.episode_window))
        self._rng = random.Random(cfg.seed)
        self._inflight: dict[str, asyncio.Future[tuple[VlmReply, float]]] = {}
        self._on_query = on_query or (lambda n: None)
        self._on_planned = on_planned or (lambda n: None)

    # ------------------------------------------------------------------ run
    async def run(self, items: Sequence[tuple[Path, Path]]) -> list[EpisodeResult]:
        """Label `items` = (episode path, root it was found under). Results keep the order.

        Raises `RunStopped` on an authentication error, after cancelling what is in flight.
        """
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(self._guarded(p, root)) for p, root in items]
        except* AuthError as eg:
            raise RunStopped(str(eg.exceptions[0])) from None
        return [t.result() for t in tasks]

    async def _guarded(self, path: Path, root: Path) -> EpisodeResult:
        async with self._window:
            if self.stopped is not None:
                return EpisodeResult(path, "failed", f"{path}: not labeled: {self.stopped}")
            try:
                return await self.label_episode(path, root)
            except AuthError:
                raise
            except BppError as e:
                return EpisodeResult(path, "failed", str(e))
            except Exception as e:  # the episode boundary: report, keep the batch going
                log.debug("internal error on %s", path, exc_info=True)
                return EpisodeResult(
                    path,
                    "failed",
                    f"{path}: internal error ({type(e).__name__}: {e}); please report it",
                )

    # ------------------------------------------------------------------ one episode
    async def label_episode(self, path: Path, root: Path) -> EpisodeResult:
        cfg, task = self.cfg, self.cfg.task
        out_path = sc.sidecar_path(path, task.name, cfg.out_dir, root)
        try:
            existing = sc.load_optional(out_path)
        except SidecarError as e:
            if not cfg.force:
                return EpisodeResult(path, "failed", f"{e} (or pass --force)")
            existing = None
        if existing is not None and existing.human_reviewed and not cfg.force:
            return EpisodeResult(
                path,
                "skipped",
                f"{path}: reviewed by a person ({existing.review.status}); --force relabels it",
            )
        sha = await asyncio.to_thread(episode_sha256, path)
        plan, detector, ep_ref = await asyncio.to_thread(self._prepare, path, sha, existing)
        if plan is None:
            return EpisodeResult(path, "skipped", f"{path}: up to date")
        self._on_planned(len(plan.requests))
        est = self._estimate_tokens(plan)
        if cfg.dry_run:
            cached = sum(self._cache_get(r) is not None for r in plan.requests)
            return EpisodeResult(
                path,
                "skipped",
                "dry run",
                queries=len(plan.requests),
                new=len(plan.requests) - cached,
                cached=cached,
                images=plan.n_images,
                frames_fetched=plan.frames_fetched,
                est_tokens=est,
            )
        try:
            queries = await asyncio.gather(*(self._answer(r) for r in plan.requests))
        finally:
            forget = getattr(self.backend, "forget", None)
            if forget is not None:
                forget(_episode_key(path, sha))
        return self._write(path, out_path, existing, plan, queries, detector, ep_ref, est)

    def _prepare(
        self, path: Path, sha: str, existing: sc.Sidecar | None
    ) -> tuple[EpisodePlan | None, sc.DetectorInfo, sc.EpisodeRef]:
        """Open the episode, decide whether it needs labeling, and plan its queries."""
        cfg, task = self.cfg, self.cfg.task
        with open_episode(path) as episode:
            cameras = tuple(episode.select_cameras(task.cameras, cfg.cameras))
            detector = sc.DetectorInfo(
                backend=self.backend.name,
                model=self.backend.model,
                rate_hz=cfg.rate_hz,
                cameras=cameras,
                use_previous=task.use_previous,
                params=tuple(sorted(self._params.items())),
            )
            ep_ref = sc.EpisodeRef(path.name, sha, episode.start_ns, episode.end_ns)
            if (
                existing is not None
                and existing.complete
                and not cfg.force
                and existing.episode.sha256 == sha
                and existing.detector == detector
                and existing.task.prompt_sha256 == task.prompt_sha256
            ):
                return None, detector, ep_ref
            if not cfg.dry_run:
                self.backend.prepare(episode, _episode_key(path, sha))
            plan = plan_episode(
                episode, task, _episode_key(path, sha), cfg.rate_hz, cfg.cameras, cfg.max_image_side
            )
        return plan, detector, ep_ref

    def _write(
        self,
        path: Path,
        out_path: Path,
        existing: sc.Sidecar | None,
        plan: EpisodePlan,
        queries: Sequence[sc.Query],
        detector: sc.DetectorInfo,
        ep_ref: sc.EpisodeRef,
        est_tokens: int,
    ) -> EpisodeResult:
        task = self.cfg.task
        edges = rising_edges([q.answer for q in queries], task.max_keyframes)
        keyframes = tuple(sc.Keyframe(plan.times_ns[k], plan.steps[k], "vlm") for k in edges)
        complete = all(q.answer != "unknown" for q in queries)
        new = sc.Sidecar(
            episode=ep_ref,
            task=sc.TaskRef(task.name, task.prompt_sha256),
            detector=detector,
            queries=tuple(queries),
            keyframes=keyframes,
            complete=complete,
            review=sc.Review(),
        )
        result = EpisodeResult(
            path,
            "labeled" if complete else "incomplete",
            queries=len(queries),
            new=sum(not q.cached for q in queries),
            cached=sum(q.cached for q in queries),
            unknown=sum(q.answer == "unknown" for q in queries),
            keyframes=len(keyframes),
            tokens=sum(q.tokens for q in queries if not q.cached),
            images=plan.n_images,
            frames_fetched=plan.frames_fetched,
            est_tokens=est_tokens,
        )
        try:
            if self.cfg.force:
                sc.overwrite_with(out_path, lambda cur: _relabeled(new, cur))
            else:
                sc.save(out_path, new, None if existing is None else existing.review.revision)
        except SidecarConflict as e:
            result.status = "conflict"
            result.message = f"{e}; not overwritten, run again to relabel"
            return result
        if not complete:
            result.message = (
                f"{path}: {result.unknown} unanswered queries; run again to retry exactly those"
            )
        return result

    def _estimate_tokens(self, plan: EpisodePlan) -> int:
        prompt = len(self.cfg.task.full_prompt) // 4 + 8
        captions = sum(len(p.caption) // 4 for p in plan.requests[0].images) if plan.requests else 0
        return plan.n_images * TOKENS_PER_IMAGE + len(plan.requests) * (prompt + captions)

    # ------------------------------------------------------------------ one query
    def _cache_key(self, request: VlmRequest) -> str | None:
        if self.cache is None:
            return None
        return request_key(self.backend.name, self.backend.model, self._params, request)

    def _cache_get(self, request: VlmRequest) -> CachedReply | None:
        key = self._cache_key(request)
        return None if key is None or self.cache is None else self.cache.get(key)

    async def _answer(self, request: VlmRequest) -> sc.Query:
        """Answer one query: cache, else ask (with retries), re-asking on unparseable text."""
        text, latency, tokens, cached = "", 0.0, 0, True
        try:
            for attempt in range(self.cfg.reasks + 1):
                req = dataclasses.replace(request, strict=attempt > 0)
                key = self._cache_key(req)
                hit = self.cache.get(key) if key is not None and self.cache is not None else None
                if hit is not None:
                    text, latency = hit.text, hit.latency_ms
                    tokens += hit.tokens_in + hit.tokens_out
                else:
                    (reply, latency), shared = await self._send_once(req, key)
                    cached = cached and shared
                    text = reply.text
                    tokens += reply.tokens_in + reply.tokens_out
                verdict = parse_answer(text)
                if verdict is not None:
                    if hit is None and not shared and key is not None and self.cache is not None:
                        self.cache.put(
                            key, CachedReply(text, reply.tokens_in, reply.tokens_out, latency)
                        )
                    return sc.Query(
                        request.t_ns, verdict, text[:2000], round(latency, 1), cached, tokens
                    )
                log.debug("unparseable reply at t=%d: %r", request.t_ns, text[:200])
        except _QueryFailed as e:
            text = f"error: {e}"
            cached = False
        except QuotaExhausted as e:  # this query stays unanswered; a later run asks it
            self.stopped = str(e)
            text = f"error: {e}"
            cached = False
        finally:
            self._on_query(1)
        return sc.Query(request.t_ns, "unknown", text[:2000], round(latency, 1), cached, tokens)

    async def _send_once(
        self, request: VlmRequest, key: str | None
    ) -> tuple[tuple[VlmReply, float], bool]:
        """`_send`, but identical requests in flight at once share one HTTP request.

        Sim episodes repeat frames (a still scene, the previous frame of one query being the
        current one of the next), so byte-identical requests are common. Returns the reply
        and whether it was shared (paid for by another query).
        """
        if key is None:
            return await self._send(request), False
        pending = self._inflight.get(key)
        if pending is not None:
            return await asyncio.shield(pending), True
        fut: asyncio.Future[tuple[VlmReply, float]] = asyncio.get_running_loop().create_future()
        self._inflight[key] = fut
        try:
            result = await self._send(request)
        except BaseException as e:
            if isinstance(e, asyncio.CancelledError):
                fut.cancel()
            else:
                fut.set_exception(e)
                fut.exception()  # retrieved here, so an unshared failure logs no warning
            raise
        else:
            fut.set_result(result)
            return result, False
        finally:
            del self._inflight[key]

    async def _send(self, request: VlmRequest) -> tuple[VlmReply, float]:
        """One request with retries. Returns (reply, latency ms). Raises `_QueryFailed`."""
        cfg = self.cfg
        last: RetryableError | None = None
        failures = 0  # failures that count against --retries
        tries = 0
        throttled_since: float | None = None
        while True:
            tries += 1
            async with self._gate.slot():
                if self.stopped is not None:  # the quota ran out: send nothing more
                    raise QuotaExhausted(self.stopped)
                t0 = time.monotonic()
                self.stats.requests += 1
                try:
                    # The backend enforces the timeout; the margin here guards against one
                    # that does not.
                    reply = await asyncio.wait_for(
                        self.backend.ask(request, cfg.timeout_s), cfg.timeout_s + 5.0
                    )
                    return reply, (time.monotonic() - t0) * 1000.0
                except TimeoutError:
                    last = RetryableError(f"no reply within {cfg.timeout_s:g} s")
                except RetryableError as e:
                    reason = daily_quota_reason(e)
                    if reason is not None:  # retrying cannot help before the quota resets
                        raise QuotaExhausted(f"{reason}; run again once it resets") from None
                    last = e
                except RequestRejected as e:
                    raise _QueryFailed(f"rejected: {e}") from None
            assert last is not None
            if last.status == 429:
                # "Slow down", not "fail": keep backing off for up to `patience_s`, so a
                # rate-limit storm delays the run instead of failing its episodes.
                now = time.monotonic()
                throttled_since = throttled_since if throttled_since is not None else now
                if now - throttled_since > cfg.patience_s:
                    raise _QueryFailed(f"still rate limited after {cfg.patience_s:g} s: {last}")
            else:
                failures += 1
                if failures > cfg.retries:
                    raise _QueryFailed(f"gave up after {tries} attempts: {last}")
            self.stats.retries += 1
            await asyncio.sleep(backoff_s(tries - 1, self._rng, retry_after_s=last.retry_after))


def _relabeled(new: sc.Sidecar, current: sc.Sidecar | None) -> sc.Sidecar:
    """`new` with the review history of the sidecar on disk kept (a forced relabel)."""
    if current is None or not current.human_reviewed:
        return new
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    history = (
        *current.review.history,
        sc.Edit("relabel", -1, 0, stamp, current.review.revision + 1),
    )
    return dataclasses.replace(new, review=sc.Review("unreviewed", 0, history))
