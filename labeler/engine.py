"""The labeling engine: episodes in, sidecars out, as one asyncio pipeline.

Every VLM request of every episode shares one in-flight limit (`concurrency`) and one
requests-per-minute limiter. Episodes are prepared (hashed, indexed, frames fetched) in
worker threads, a bounded window of them at a time, so decoding overlaps with requests and
memory stays flat. Each query is answered from the response cache when possible; otherwise
it is sent with retries (capped full-jitter backoff, Retry-After honoured, 400 never
retried) and re-asked strictly when the reply cannot be parsed. Failures stay inside their
episode, except an authentication error, which stops the run.

A run can also be stopped (`Labeler.stop`: a signal, the daily quota, a failing response
cache, a VLM server that never answered): nothing more is sent, requests in flight are
dropped, and every episode already begun still writes what was answered; episodes not yet
begun are left for the next run. An episode is leased (`data_schemas.sidecar.EpisodeLeases`)
while it is labeled, so two runs on one folder never pay for one episode twice.
"""

from __future__ import annotations

import asyncio
import contextlib
import dataclasses
import logging
import os
import random
import time
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TypeVar

from data_schemas import sidecar as sc
from data_schemas.errors import BppError, SidecarError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import open_episode
from labeler.cache import CachedReply, ResponseCache, request_key
from labeler.errors import CacheError, QuotaExhausted, RunStopped
from labeler.executors.base import Gate
from labeler.executors.gate import LocalGate
from labeler.guards import cannot_connect, check_rate, check_writable, os_error_line
from labeler.limits import backoff_s
from labeler.parse import parse_answer
from labeler.plan import EpisodePlan, plan_episode
from labeler.quota import daily_quota_reason
from labeler.records import EpisodeResult, LabelConfig, Status
from labeler.vlm.base import (
    AuthError,
    ForgetsEpisodes,
    RequestRejected,
    RetryableError,
    VlmBackend,
    VlmReply,
    VlmRequest,
)
from labeler.writing import labeler_info, same_labeling, up_to_date, write_sidecar

log = logging.getLogger("bpp.labeler")

T = TypeVar("T")
#: Tokens an image of <= 384 px per side costs on Gemini-class models: one 768 x 768 tile
#: (the per-model table is `labeler.vlm.pricing.image_tokens`).
TOKENS_PER_IMAGE = 258
#: Seconds between tries for the lease of an episode another run is labeling.
LEASE_POLL_S = 0.2


class _QueryFailed(Exception):
    pass


class _Stopped(_QueryFailed):
    """The run was stopped before this query got an answer."""


class _Probing:
    """`_attempt`'s answer when it gave its slot back to wait for the probe (see `_send`)."""


_PROBING = _Probing()


@dataclass
class RunStats:
    requests: int = 0
    retries: int = 0
    #: Replies received (any parseable or not); 0 means the server never answered.
    replies: int = 0
    started: float = field(default_factory=time.monotonic)


def _episode_key(path: Path, sha: str) -> str:
    """Identifies one episode within a run (identical files at two paths stay apart).

    Valid text even for a file name that is not UTF-8 (its bytes are shown as escapes).
    """
    name = os.fsencode(path).decode("utf-8", "backslashreplace")
    return f"{sha}:{name}"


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
        #: Why the run stopped early (quota, signal, cache fault), else None; later episodes
        #: are not begun.
        self.stopped: str | None = None
        #: True when `stop` came from a signal (episodes not begun are skipped, not failed).
        self.interrupted = False
        self._stop_event: asyncio.Event | None = None  # any stop: send nothing more
        self._drop_event: asyncio.Event | None = None  # a signal: drop requests in flight
        self.leases = sc.EpisodeLeases()
        self._told_waiting = False
        #: True when the run stopped because no connection to the server ever worked.
        self.server_unreachable = False
        #: The query probing a server that has not answered yet (see `_send`).
        self._probe: object | None = None
        self._probe_done = asyncio.Event()
        #: Distinct request keys counted by a dry run (identical requests are sent once).
        self._dry_keys: set[str] = set()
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
        self._stop_event, self._drop_event = asyncio.Event(), asyncio.Event()
        self._probe, self._probe_done = None, asyncio.Event()
        if self.stopped is not None:
            self._stop_event.set()
            if self.interrupted:
                self._drop_event.set()
        try:
            async with asyncio.TaskGroup() as tg:
                tasks = [tg.create_task(self._guarded(p, root)) for p, root in items]
        except* AuthError as eg:
            raise RunStopped(str(eg.exceptions[0])) from None
        finally:
            self.leases.close()
        return [t.result() for t in tasks]

    def stop(self, reason: str, interrupted: bool = False) -> None:
        """Stop the run: send nothing more and keep what was answered. Requests in flight
        still get their (paid) answers, unless `interrupted` (a signal): then they are
        dropped, so the run ends at once.

        Safe to call from a signal handler installed with `loop.add_signal_handler`.
        """
        if self.stopped is None:
            self.stopped = reason
        self.interrupted = self.interrupted or interrupted
        if self._stop_event is not None:
            self._stop_event.set()
        if interrupted and self._drop_event is not None:
            self._drop_event.set()

    async def _until(self, ev: asyncio.Event | None, aw: Awaitable[T]) -> T:
        """Await `aw`, unless `ev` is set first: then cancel it and raise `_Stopped`."""
        if ev is None:
            return await aw
        if ev.is_set():
            if asyncio.iscoroutine(aw):
                aw.close()
            raise _Stopped(self.stopped or "run stopped")
        task = asyncio.ensure_future(aw)
        waiter = asyncio.ensure_future(ev.wait())
        try:
            await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
        except asyncio.CancelledError:
            task.cancel()
            raise
        finally:
            waiter.cancel()
        if task.done():
            return task.result()
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError, Exception):
            await task
        raise _Stopped(self.stopped or "run stopped")

    async def _guarded(self, path: Path, root: Path) -> EpisodeResult:
        async with self._window:
            if self.stopped is not None:
                if self.interrupted:
                    return EpisodeResult(path, "skipped", f"{path}: not begun ({self.stopped})")
                return EpisodeResult(path, "failed", f"{path}: not labeled: {self.stopped}")
            try:
                return await self.label_episode(path, root)
            except AuthError:
                raise
            except BppError as e:
                return EpisodeResult(path, "failed", str(e))
            except OSError as e:  # unreadable episode, read-only folder, disk full
                return EpisodeResult(path, "failed", os_error_line(path, e))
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
        if cfg.dry_run:
            return await self._label_leased(path, out_path)
        check_writable(path, out_path, cfg.out_dir is not None)
        while not self.leases.try_acquire(out_path):  # another run is labeling it: wait
            if not self._told_waiting:
                self._told_waiting = True
                log.warning(
                    "another bpp-label run is labeling episodes here (%s); waiting for those "
                    "instead of paying for them twice",
                    path.name,
                )
            try:
                await self._until(self._stop_event, asyncio.sleep(LEASE_POLL_S))
            except _Stopped:
                return EpisodeResult(path, "skipped", f"{path}: not begun ({self.stopped})")
        try:
            return await self._label_leased(path, out_path)
        finally:
            self.leases.release(out_path)

    async def _label_leased(self, path: Path, out_path: Path) -> EpisodeResult:
        cfg = self.cfg
        try:
            existing = sc.load_optional(out_path)
        except SidecarError as e:
            if not cfg.force:
                return EpisodeResult(
                    path,
                    "failed",
                    f"{e}; or relabel only this episode: run the same command on {path} "
                    "alone with --force (the old file is kept beside it as .bak)",
                )
            existing = None
        if existing is not None and existing.human_reviewed and not cfg.force:
            return EpisodeResult(
                path,
                "skipped",
                f"{path}: reviewed by a person ({existing.review.status}); --force on this "
                "episode alone relabels it (the review is kept beside it as .bak)",
            )
        sha = await asyncio.to_thread(episode_sha256, path)
        plan, detector, ep_ref = await asyncio.to_thread(self._prepare, path, sha, existing)
        if plan is None:
            return EpisodeResult(path, "skipped", f"{path}: up to date")
        # Answers already in an incomplete sidecar of the same episode and settings are kept:
        # a re-run asks only what is still unknown, even without the response cache.
        known: dict[int, sc.Query] = {}
        if (
            existing is not None
            and not cfg.force
            and same_labeling(existing, detector, cfg.task.prompt_sha256, lambda: sha)
        ):
            known = {q.t_ns: q for q in existing.queries if q.answer != "unknown"}
        self._on_planned(len(plan.requests))
        est = self._estimate_tokens(plan)
        if cfg.dry_run:
            new = sum(self._dry_new(r) for r in plan.requests if r.t_ns not in known)
            return EpisodeResult(
                path,
                "skipped",
                "dry run",
                queries=len(plan.requests),
                new=new,
                cached=len(plan.requests) - new,
                images=plan.n_images,
                frames_fetched=plan.frames_fetched,
                est_tokens=est,
            )
        try:
            queries = await asyncio.gather(
                *(self._answer(r, known.get(r.t_ns)) for r in plan.requests)
            )
        finally:
            if isinstance(self.backend, ForgetsEpisodes):
                self.backend.forget(_episode_key(path, sha))
        if (self.interrupted or self.server_unreachable) and all(
            q.answer == "unknown" for q in queries
        ):  # nothing was answered: leave no sidecar behind
            status: Status = "skipped" if self.interrupted else "failed"
            return EpisodeResult(path, status, f"{path}: not labeled: {self.stopped}")
        return write_sidecar(
            path, out_path, existing, plan, queries, detector, ep_ref, est, cfg.task, cfg.force
        )

    def _dry_new(self, request: VlmRequest) -> bool:
        """Dry run: whether `request` would be sent (not cached, not identical to one before)."""
        key = self._cache_key(request)
        if key is None:
            return True
        if key in self._dry_keys or self._cache_lookup(key) is not None:
            return False
        self._dry_keys.add(key)
        return True

    def _prepare(
        self, path: Path, sha: str, existing: sc.Sidecar | None
    ) -> tuple[EpisodePlan | None, sc.LabelerInfo, sc.EpisodeRef]:
        """Open the episode, decide whether it needs labeling, and plan its queries."""
        cfg, task = self.cfg, self.cfg.task
        with open_episode(path) as episode:
            cameras = tuple(episode.select_cameras(task.cameras, cfg.cameras))
            detector = labeler_info(self.backend, self._params, cfg, cameras)
            ep_ref = sc.EpisodeRef(path.name, sha, episode.start_ns, episode.end_ns)
            if up_to_date(existing, detector, task.prompt_sha256, lambda: sha, cfg.force):
                return None, detector, ep_ref
            check_rate(episode, cameras, cfg.rate_hz)
            if not cfg.dry_run:
                self.backend.prepare(episode, _episode_key(path, sha))
            plan = plan_episode(
                episode, task, _episode_key(path, sha), cfg.rate_hz, cfg.cameras, cfg.max_image_side
            )
        return plan, detector, ep_ref

    def _estimate_tokens(self, plan: EpisodePlan) -> int:
        prompt = len(self.cfg.task.full_prompt) // 4 + 8
        captions = sum(len(p.caption) // 4 for p in plan.requests[0].images) if plan.requests else 0
        return plan.n_images * TOKENS_PER_IMAGE + len(plan.requests) * (prompt + captions)

    # ------------------------------------------------------------------ one query
    def _cache_key(self, request: VlmRequest) -> str | None:
        if self.cache is None:
            return None
        return request_key(self.backend.name, self.backend.model, self._params, request)

    def _cache_lookup(self, key: str) -> CachedReply | None:
        if self.cache is None:
            return None
        try:
            return self.cache.get(key)
        except CacheError as e:
            self._cache_failed(e)
            return None

    def _cache_store(self, key: str, reply: CachedReply) -> None:
        if self.cache is None:
            return
        try:
            self.cache.put(key, reply)
        except CacheError as e:
            self._cache_failed(e)

    def _cache_failed(self, e: CacheError) -> None:
        """The cache broke mid-run (disk full, read-only): stop, keep what was answered."""
        self.cache = None
        self.stop(
            f"the response cache failed ({e}); the answers received are written to the "
            "sidecars; free the disk or pass another --cache (or --no-cache) and run again"
        )

    async def _answer(self, request: VlmRequest, known: sc.Query | None = None) -> sc.Query:
        """Answer one query: from the sidecar being redone (`known`), the cache, else ask
        (with retries), re-asking on unparseable text."""
        if known is not None:
            self._on_query(1)
            return dataclasses.replace(known, cached=True)
        text, latency, tokens, cached = "", 0.0, 0, True
        try:
            for attempt in range(self.cfg.reasks + 1):
                req = dataclasses.replace(request, strict=attempt > 0)
                key = self._cache_key(req)
                hit = self._cache_lookup(key) if key is not None else None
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
                    if hit is None and not shared and key is not None:
                        self._cache_store(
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
            self.stop(str(e))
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
        """One request with retries. Returns (reply, latency ms). Raises `_QueryFailed`.

        While the server has never answered and a connection to it has failed, one query
        (the probe) goes on retrying and the others wait: a server that is not there costs
        one query's retries, not every query's, and the run stops naming the cause.
        """
        me = asyncio.current_task()
        try:
            return await self._send_retrying(request, me)
        finally:
            if self._probe is me:
                self._release_probe()

    def _release_probe(self) -> None:
        self._probe = None
        self._probe_done.set()
        self._probe_done = asyncio.Event()

    async def _wait_for_probe(self, me: object) -> None:
        while self._probe is not None and self._probe is not me and self.stats.replies == 0:
            await self._until(self._stop_event, self._probe_done.wait())

    async def _send_retrying(self, request: VlmRequest, me: object) -> tuple[VlmReply, float]:
        cfg = self.cfg
        failures = 0  # failures that count against --retries
        tries = 0
        throttled_since: float | None = None
        while True:
            tries += 1
            await self._wait_for_probe(me)
            got = await self._attempt(request)
            if isinstance(got, _Probing):
                tries -= 1
                continue
            if not isinstance(got, RetryableError):
                self.stats.replies += 1
                if self._probe is me:
                    self._release_probe()
                return got
            last = got
            if self.stats.replies == 0 and cannot_connect(last):
                if self._probe is None:
                    self._probe = me
            elif self._probe is me:  # the server is there (it answered HTTP)
                self._release_probe()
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
                    if self.stats.replies == 0 and cannot_connect(last):
                        # not one reply and no connection: the server is not there
                        self.server_unreachable = True
                        self.stop(
                            f"the VLM server never answered ({tries} attempts, last: {last}); "
                            "check that it is running and --base-url"
                        )
                    raise _QueryFailed(f"gave up after {tries} attempts: {last}")
            self.stats.retries += 1
            delay = backoff_s(tries - 1, self._rng, retry_after_s=last.retry_after)
            await self._until(self._stop_event, asyncio.sleep(delay))

    async def _attempt(
        self, request: VlmRequest
    ) -> tuple[VlmReply, float] | RetryableError | _Probing:
        """One attempt through the gate: the reply and its latency, or the retryable error."""
        try:
            return await self._attempt_in_slot(request)
        except QuotaExhausted as e:  # stop before a waiting query takes the freed slot
            self.stop(str(e))
            raise

    async def _attempt_in_slot(
        self, request: VlmRequest
    ) -> tuple[VlmReply, float] | RetryableError | _Probing:
        cfg = self.cfg
        async with contextlib.AsyncExitStack() as stack:
            # Waiting for a slot (in-flight limit, --rpm pacing) ends when the run stops.
            await self._until(self._stop_event, stack.enter_async_context(self._gate.slot()))
            if self.stopped is not None:  # stopped while waiting for the slot: send nothing
                raise _Stopped(self.stopped)
            probe = self._probe
            if probe is not None and probe is not asyncio.current_task():
                return _PROBING  # a probe began while this waited for the slot
            t0 = time.monotonic()
            self.stats.requests += 1
            try:
                # The backend enforces the timeout; the margin here guards against one that
                # does not. A signal drops the request; other stops let it finish (paid).
                reply = await self._until(
                    self._drop_event,
                    asyncio.wait_for(self.backend.ask(request, cfg.timeout_s), cfg.timeout_s + 5.0),
                )
                return reply, (time.monotonic() - t0) * 1000.0
            except TimeoutError:
                return RetryableError(f"no reply within {cfg.timeout_s:g} s")
            except RetryableError as e:
                reason = daily_quota_reason(e)
                if reason is not None:  # retrying cannot help before the quota resets
                    raise QuotaExhausted(f"{reason}; run again once it resets") from None
                return e
            except RequestRejected as e:
                raise _QueryFailed(f"rejected: {e}") from None
