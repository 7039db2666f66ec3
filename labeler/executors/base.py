"""The executor contract: the `Gate` every request passes, what an executor is given
(`ExecutorJob`) and what it hands back (`Executed`).

An executor labels the episodes of one run (in this process, or as Ray tasks) with the
backend and cache the run prepared; the run (`labeler.run`) does the quota preflight and
the batch stage before it and the reporting after it.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Literal, Protocol

if TYPE_CHECKING:
    from labeler.cache import ResponseCache
    from labeler.quota import DailyQuota
    from labeler.records import EpisodeResult, LabelConfig
    from labeler.vlm.base import BackendConfig, VlmBackend

#: Where the episodes are labeled: this process, or Ray tasks over a cluster.
ExecutorName = Literal["local", "ray"]
#: (episode path, the root it was found under), in discovery order.
Items = list[tuple[Path, Path]]


class Gate(Protocol):
    """Hands out request slots. `slot()` raises `labeler.errors.QuotaExhausted` at the quota."""

    def slot(self) -> contextlib.AbstractAsyncContextManager[None]: ...


@dataclass(frozen=True)
class ExecutorJob:
    """What an executor needs to label the run's episodes."""

    cfg: LabelConfig
    #: The backend to ask (after a batch stage: one that only serves cached answers).
    backend: VlmBackend = field(repr=False)
    #: The open response cache (None: not used) and its file (Ray workers open their own).
    cache: ResponseCache | None
    cache_path: Path | None
    #: The daily quota every request counts against, if any.
    quota: DailyQuota | None
    #: How workers rebuild the backend (Ray): registry name and settings (with the key).
    vlm: str
    backend_cfg: BackendConfig = field(repr=False)
    #: The answers came from a batch job: workers serve only cached answers too.
    cache_only: bool = False
    ray_address: str | None = None
    spread_days: bool = False
    quiet: bool = False


@dataclass(frozen=True)
class Executed:
    """What an executor did: results in the order of the items, requests and retries sent,
    and why the run ended early, if it did."""

    results: tuple[EpisodeResult, ...] = ()
    requests: int = 0
    retries: int = 0
    #: Stopped early (quota, cache fault, dead server): episodes not begun wait for a rerun.
    stopped: str | None = None
    #: The stop came from a server no connection ever reached.
    server_unreachable: bool = False
    #: Why the run could not go on at all (bad credentials); nothing more was sent.
    fatal: str | None = None
    #: The signal that interrupted the run (SIGINT/SIGTERM), if one did.
    interrupted: int | None = None


class Executor(Protocol):
    def __call__(self, job: ExecutorJob, items: Items) -> Executed: ...
