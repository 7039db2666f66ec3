"""The `--batch` run: find the uncached queries, submit or resume jobs, fill the cache.

Episodes the engine would not label are passed over (a sidecar current by its rule,
`labeler.writing.up_to_date`; without --force, one reviewed by a person or unreadable); the
others are planned one by one (frames decoded, requests built exactly as the live run
builds them, so cache keys match); requests the cache cannot answer are cut into jobs of
at most `MAX_JOB_REQUESTS` requests and `MAX_JOB_BYTES` of images, each submitted as soon as
it is full (memory stays bounded) unless the state file already holds a job for exactly
those keys. Then every job is polled every `poll_s` seconds until it ends; answers that
parse are committed to the cache (one by one), error entries and missing answers are not,
so the engine leaves those queries unknown and the next run submits only them.
"""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from data_schemas import sidecar as sc
from data_schemas.episode import Episode
from data_schemas.errors import BppError, SidecarError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import open_episode
from labeler.batch.base import BatchProvider
from labeler.batch.providers import make_provider
from labeler.batch.state import BatchState, JobRecord, keys_digest, state_path
from labeler.cache import CachedReply, ResponseCache, request_key
from labeler.errors import BatchApiError
from labeler.parse import parse_answer
from labeler.plan import plan_episode
from labeler.records import LabelConfig
from labeler.vlm.base import BackendConfig, VlmBackend, VlmReply, VlmRequest
from labeler.writing import labeler_info, up_to_date

log = logging.getLogger("bpp.labeler")

#: Requests per job (keeps each result download and each retry small).
MAX_JOB_REQUESTS = 2000
#: Image bytes per job before base64; Gemini limits inline batch requests to ~20 MB.
MAX_JOB_BYTES = 12 << 20


@dataclass
class BatchReport:
    """What the batch stage did; `requests_sent` counts requests in newly submitted jobs."""

    queries_pending: int = 0
    jobs_submitted: int = 0
    jobs_resumed: int = 0
    requests_sent: int = 0
    answered: int = 0
    errored: int = 0
    missing: int = 0
    unparseable: int = 0
    jobs_failed: int = 0
    failures: list[str] = field(default_factory=list)

    def line(self) -> str:
        return (
            f"batch: {self.queries_pending} queries to answer; {self.jobs_submitted} jobs "
            f"submitted ({self.requests_sent} requests), {self.jobs_resumed} resumed; "
            f"{self.answered} answered, {self.errored} errors, {self.missing} missing, "
            f"{self.unparseable} unparseable, {self.jobs_failed} jobs failed"
        )


@dataclass
class _Job:
    digest: str
    job_id: str
    keys: list[str]


def _on_disk(out: Path, cfg: LabelConfig) -> tuple[bool, sc.Sidecar | None]:
    """(whether the engine leaves the episode alone whatever its settings, the sidecar at
    `out` or None). Without `--force` it labels nothing over an unreadable sidecar (it
    reports the file) or one reviewed by a person."""
    try:
        existing = sc.load_optional(out)
    except SidecarError:
        return not cfg.force, None
    return existing is not None and existing.human_reviewed and not cfg.force, existing


def _up_to_date(
    existing: sc.Sidecar | None, episode: Episode, path: Path, cfg: LabelConfig, backend: VlmBackend
) -> bool:
    """`existing` is current by the engine's rule (`labeler.writing.up_to_date`) for the
    open `episode` at `path`, which is hashed only when everything else matches."""
    cameras = episode.select_cameras(cfg.task.cameras, cfg.cameras)
    detector = labeler_info(backend, backend.params(), cfg, cameras)
    return up_to_date(
        existing, detector, cfg.task.prompt_sha256, lambda: episode_sha256(path), cfg.force
    )


def _to_ask(
    path: Path, root: Path, cfg: LabelConfig, backend: VlmBackend
) -> tuple[VlmRequest, ...]:
    """The requests the engine would send for the episode at `path` (found under `root`),
    built exactly as it builds them; none when its sidecar is current or left alone, or when
    the episode cannot be read (the engine reports that for the episode)."""
    out = sc.sidecar_path(path, cfg.task.name, cfg.out_dir, root)
    left_alone, existing = _on_disk(out, cfg)
    if left_alone:
        return ()
    try:
        with open_episode(path) as episode:
            if _up_to_date(existing, episode, path, cfg, backend):
                return ()
            plan = plan_episode(
                episode, cfg.task, str(path), cfg.rate_hz, cfg.cameras, cfg.max_image_side
            )
    except (BppError, OSError) as e:
        log.debug("batch: skipping %s: %s", path, e)
        return ()
    return plan.requests


def run_batch(
    cfg: LabelConfig,
    backend: VlmBackend,
    backend_cfg: BackendConfig,
    cache: ResponseCache,
    items: Sequence[tuple[Path, Path]],
    *,
    poll_s: float = 30.0,
    quiet: bool = False,
    provider: BatchProvider | None = None,
) -> BatchReport:
    """Answer the uncached queries of `items` through batch jobs; fills `cache`.

    Raises `labeler.errors.RunStopped` on bad credentials, `BatchApiError` when a job
    cannot be submitted (jobs already submitted stay in the state file).
    """
    provider = provider or make_provider(backend, backend_cfg)
    state = BatchState(state_path(cache.path))
    report = BatchReport()
    params = backend.params()
    jobs: list[_Job] = []
    chunk: list[tuple[str, VlmRequest]] = []
    chunk_bytes = 0
    seen: set[str] = set()

    def say(msg: str) -> None:
        if not quiet:
            print(msg, file=sys.stderr)

    def seal() -> None:
        nonlocal chunk, chunk_bytes
        if not chunk:
            return
        keys = [k for k, _ in chunk]
        digest = keys_digest(keys)
        record = state.get(digest)
        if record is None:
            job_id = provider.submit(chunk, f"bpp-{cfg.task.name}-{digest[:12]}")
            state.put(
                digest, JobRecord(provider.name, job_id, backend.model, len(chunk), time.time())
            )
            report.jobs_submitted += 1
            report.requests_sent += len(chunk)
            say(f"batch: submitted {job_id} ({len(chunk)} requests)")
        else:
            job_id = record.job_id
            report.jobs_resumed += 1
            say(f"batch: resuming {job_id} ({len(chunk)} requests)")
        jobs.append(_Job(digest, job_id, keys))
        chunk, chunk_bytes = [], 0

    try:
        for path, root in items:
            for request in _to_ask(path, root, cfg, backend):
                key = request_key(backend.name, backend.model, params, request)
                if key in seen or cache.get(key) is not None:
                    continue
                seen.add(key)
                size = sum(len(img.jpeg) for img in request.images)
                if chunk and (len(chunk) >= MAX_JOB_REQUESTS or chunk_bytes + size > MAX_JOB_BYTES):
                    seal()
                chunk.append((key, request))
                chunk_bytes += size
            report.queries_pending = len(seen)
        seal()
        _wait(provider, state, cache, jobs, report, poll_s, say)
    finally:
        provider.close()
    return report


def _wait(
    provider: BatchProvider,
    state: BatchState,
    cache: ResponseCache,
    jobs: list[_Job],
    report: BatchReport,
    poll_s: float,
    say: Callable[[str], None],
) -> None:
    pending = list(jobs)
    while pending:
        still: list[_Job] = []
        for job in pending:
            try:
                status = provider.poll(job.job_id)
            except BatchApiError as e:  # transient: the job is polled again
                log.warning("%s", e)
                still.append(job)
                continue
            if status.phase == "running":
                still.append(job)
                continue
            if status.phase == "failed":
                report.jobs_failed += 1
                report.failures.append(f"{job.job_id}: {status.state} {status.detail}".strip())
                say(f"batch: {job.job_id} ended {status.state}; its queries stay unanswered")
                state.drop(job.digest)
                continue
            _collect(provider.results(job.job_id, job.keys), job, cache, report)
            say(f"batch: {job.job_id} {status.state}")
            state.drop(job.digest)
        pending = still
        if pending:
            time.sleep(poll_s)


def _collect(
    results: dict[str, VlmReply | str], job: _Job, cache: ResponseCache, report: BatchReport
) -> None:
    for key in job.keys:
        got = results.get(key)
        if got is None:
            report.missing += 1
        elif isinstance(got, str):
            report.errored += 1
        elif parse_answer(got.text) is None:
            report.unparseable += 1  # not cached: asked again (live or batch) later
        else:
            cache.put(key, CachedReply(got.text, got.tokens_in, got.tokens_out, 0.0))
            report.answered += 1
