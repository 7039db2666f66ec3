"""The batch provider contract: a Protocol, the job states it reports, the optional
backend capability a provider may need, and what every provider shares (its HTTP client,
the jobs it polled).

A provider turns keyed requests into one remote job (`submit`), reports its state (`poll`)
and, once it has ended, its answers keyed as submitted (`results`). Failures it raises are
`labeler.errors.BatchApiError` (the run keeps the job for the next try) or
`labeler.errors.RunStopped` (bad credentials).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Literal, Protocol, runtime_checkable

if TYPE_CHECKING:
    import httpx2

    from labeler.vlm.base import VlmReply, VlmRequest

JobPhase = Literal["running", "succeeded", "failed"]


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


@runtime_checkable
class BuildsContents(Protocol):
    """A backend that builds the provider-native request body (Gemini `contents`), so a
    batch job sends exactly what the live backend would."""

    def contents(self, request: VlmRequest) -> list[Any]: ...


def provider_http_client() -> httpx2.Client:
    """The HTTP client a provider's SDK talks through: long reads (result files are large)
    and loopback servers reached directly, never through a proxy from the environment."""
    import httpx2

    from labeler.vlm.http_errors import LOOPBACK_HOSTS

    return httpx2.Client(
        timeout=httpx2.Timeout(300.0, connect=30.0),
        mounts={f"all://{host}": None for host in LOOPBACK_HOSTS},
    )


def last_polled(jobs: dict[str, Any], job_id: str, poll: Callable[[str], object]) -> Any:
    """The job object `poll` last stored in `jobs` under `job_id`; polled once first when
    this process has not polled it (the run resumed a job from the state file)."""
    if job_id not in jobs:
        poll(job_id)
    return jobs[job_id]
