"""Batch providers: a Protocol, the job states they report, and a registry.

A provider turns keyed requests into one remote job (`submit`), reports its state (`poll`)
and, once it has ended, its answers keyed as submitted (`results`). Failures it raises are
`BatchApiError` (the run keeps the job for the next try) or `labeler.engine.RunStopped`
(bad credentials).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal, Protocol

from data_schemas.errors import BppError

if TYPE_CHECKING:
    from labeler.vlm import BackendConfig
    from labeler.vlm.base import VlmBackend, VlmReply, VlmRequest

JobPhase = Literal["running", "succeeded", "failed"]


class BatchApiError(BppError):
    """A batch API call failed (the message is one line, without the key)."""


@dataclass(frozen=True)
class JobStatus:
    """`phase`; `state` as the provider names it; `detail` a short reason when failed."""

    phase: JobPhase
    state: str
    detail: str = ""


class BatchProvider(Protocol):
    name: str

    def submit(self, requests: Sequence[tuple[str, VlmRequest]], label: str) -> str:
        """Create one job answering `requests` = (cache key, request). Returns the job id."""
        ...

    def poll(self, job_id: str) -> JobStatus: ...

    def results(self, job_id: str, keys: Sequence[str]) -> dict[str, VlmReply | str]:
        """Answers by key: a reply, or an error text for a request the job failed.

        `keys`: the job's request keys in submission order (for answers without their key).
        """
        ...

    def close(self) -> None: ...


def _gemini(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    from labeler.batch.gemini_jobs import GeminiBatch

    return GeminiBatch(backend, cfg)


def _openai(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    from labeler.batch.openai_jobs import OpenAIBatch

    return OpenAIBatch(backend, cfg)


PROVIDERS: dict[str, Callable[[VlmBackend, BackendConfig], BatchProvider]] = {
    "gemini": _gemini,
    "openai": _openai,
}


def make_provider(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    """The batch provider for `backend` (same model and generation settings)."""
    try:
        factory = PROVIDERS[backend.name]
    except KeyError:
        raise BatchApiError(
            f"--batch: backend {backend.name!r} has no batch API; use --vlm gemini or openai"
        ) from None
    return factory(backend, cfg)
