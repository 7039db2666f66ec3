"""The executor contract: the `Gate` every request passes, the run's plan (`RunPlan`, built
by the commands), what an executor is given (`ExecutorJob`: the plan and what the run
opened) and what it hands back (`Executed`).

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
    from labeler.vlm.pricing import RunCost

#: Where the episodes are labeled: this process, or Ray tasks over a cluster.
ExecutorName = Literal["local", "ray"]
#: (episode path, the root it was found under), in discovery order.
Items = list[tuple[Path, Path]]


class Gate(Protocol):
    """Hands out request slots. `slot()` raises `labeler.errors.QuotaExhausted` at the quota."""

    def slot(self) -> contextlib.AbstractAsyncContextManager[None]: ...


@dataclass(frozen=True)
class RunPlan:
    """One labeling run, resolved: what labels, with which budget, where it runs."""

    cfg: LabelConfig
    #: Registry name of the backend and its settings (with the key; Ray workers and batch
    #: providers rebuild from them).
    vlm: str
    backend_cfg: BackendConfig = field(repr=False)
    #: The backend, built once when planning (a bad name or setting is a usage error before
    #: any episode is read). `run` closes it.
    backend: VlmBackend = field(repr=False, compare=False)
    executor: ExecutorName = "local"
    #: The response cache file; None: no cache (--no-cache, or a backend not cacheable).
    cache_path: Path | None = None
    #: At most `rpd` requests per UTC day, counted in `quota_path`; `spread_days` waits for
    #: the next day at the quota instead of stopping.
    rpd: int | None = None
    quota_path: Path | None = None
    spread_days: bool = False
    #: Send the uncached queries as batch jobs first (they fill the cache), polled every
    #: `poll_s` seconds.
    batch: bool = False
    poll_s: float = 30.0
    ray_address: str | None = None
    quiet: bool = False
    #: The cost line printed after the summary; None prints none.
    cost: RunCost | None = None


@dataclass(frozen=True)
class ExecutorJob:
    """What an executor needs to label the run's episodes: the plan (every setting, read as
    `job.plan.<field>`) and what the run opened for it."""

    plan: RunPlan = field(repr=False)
    #: The backend to ask: the plan's, metered (after a batch stage: one that only serves
    #: cached answers). Executors ask and close this one, never `plan.backend`.
    backend: VlmBackend = field(repr=False)
    #: The open response cache (None: not used); Ray workers open `plan.cache_path` instead.
    cache: ResponseCache | None
    #: The daily quota every request counts against, if any.
    quota: DailyQuota | None
    #: The answers came from a batch job: workers serve only cached answers too.
    cache_only: bool = False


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
