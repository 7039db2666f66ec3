"""`--executor ray`: label episodes as Ray tasks, one episode per task, one budget for all.

Each task runs the ordinary engine on one episode in whichever worker Ray picks, so frames
are decoded where the task runs (on a cluster: put the data on storage every node sees).
Every request attempt borrows a slot from one `GateActor` (in-flight limit, rpm, rpd), so
the budget is global, not a per-worker guess. The task that labels an episode is its only
writer (the sidecar save is compare-and-swap besides). Answers are committed to the shared
SQLite cache one by one (WAL mode; several processes on one machine share it safely), so
when a worker is killed Ray runs its task again elsewhere and only the requests that were
in flight are paid twice. SQLite WAL needs one host: on a multi-node cluster give each node
its own `--cache` path on local disk (answers are then shared per node only) - never a
network file system, where WAL locking is not safe.
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from labeler.engine import Labeler
from labeler.errors import RunStopped
from labeler.executors.base import Executed, ExecutorJob, Items
from labeler.records import EpisodeResult, LabelConfig
from labeler.vlm.base import BackendConfig

#: Seconds a lease may stay out past the request timeout before the gate takes it back.
LEASE_MARGIN_S = 10.0
#: How often Ray runs a task again after its worker died.
TASK_RETRIES = 3


@dataclass(frozen=True)
class RayRunSpec:
    """What every task needs to rebuild the run in its worker (all picklable).

    The backend is rebuilt from `backend_name` + `backend_cfg` in each worker (SDK clients
    do not travel); note that `backend_cfg.api_key` travels with the task to the workers.
    """

    cfg: LabelConfig
    backend_name: str
    backend_cfg: BackendConfig
    cache_path: Path | None
    #: Wrap the backend so that only cached answers are used (after a batch job).
    cache_only: bool = False


@dataclass
class RayRunResult:
    results: list[EpisodeResult]
    requests: int
    retries: int
    stopped: str | None
    #: Request slots the gate lent, and the most out at once.
    lent: int
    max_in_flight: int


def label_one(
    spec: RayRunSpec, path: Path, root: Path, gate_actor: Any
) -> tuple[EpisodeResult, int, int]:
    """Label one episode in this worker. Returns (result, requests sent, retries)."""
    import ray

    from labeler.cache import ResponseCache
    from labeler.executors.ray_gate import RayGate
    from labeler.vlm import make_backend

    stopped = ray.get(gate_actor.stopped.remote())
    if stopped is not None:
        return EpisodeResult(path, "failed", f"{path}: not labeled: {stopped}"), 0, 0
    backend = make_backend(spec.backend_name, spec.backend_cfg)
    if spec.cache_only:
        from labeler.batch.cache_only import CacheOnlyBackend

        backend = CacheOnlyBackend(backend)
    cache = ResponseCache(spec.cache_path) if spec.cache_path is not None else None
    node = ray.get_runtime_context().get_node_id()
    labeler = Labeler(spec.cfg, backend, cache, gate=RayGate(gate_actor, node))

    async def go() -> list[EpisodeResult]:
        try:
            return await labeler.run([(path, root)])
        finally:
            await backend.aclose()

    try:
        (result,) = asyncio.run(go())
    finally:
        if cache is not None:
            cache.close()
    if labeler.stopped is not None:  # a per-day 429 seen here stops the other workers too
        gate_actor.stop.remote(labeler.stopped)
    return result, labeler.stats.requests, labeler.stats.retries


def run_ray(
    spec: RayRunSpec,
    items: Sequence[tuple[Path, Path]],
    *,
    address: str | None = None,
    rpd: int | None = None,
    quota_path: Path | None = None,
    quota_scope: str = "",
    spread_days: bool = False,
    on_done: Callable[[EpisodeResult], None] | None = None,
) -> RayRunResult:
    """Label `items` = (episode, root) over the Ray cluster at `address` (None: the one
    already initialised in this process, else a new local one). Results keep the order.

    Raises `labeler.errors.RunStopped` if a task hit an authentication error.
    """
    import ray
    from ray.util.scheduling_strategies import NodeAffinitySchedulingStrategy

    from labeler.executors.ray_gate import gate_actor_class

    if not ray.is_initialized():
        ray.init(address=address, log_to_driver=False)
    cfg = spec.cfg
    here = ray.get_runtime_context().get_node_id()
    gate = (
        gate_actor_class()
        .options(scheduling_strategy=NodeAffinitySchedulingStrategy(here, soft=False))
        .remote(
            concurrency=cfg.concurrency,
            rpm=cfg.rpm,
            lease_s=cfg.timeout_s + LEASE_MARGIN_S,
            quota_path=quota_path,
            quota_scope=quota_scope,
            rpd=rpd,
            spread_days=spread_days,
            node_id=here,
        )
    )
    task = ray.remote(num_cpus=1, max_retries=TASK_RETRIES, retry_exceptions=False)(label_one)
    refs = [task.remote(spec, p, root, gate) for p, root in items]
    index = {ref: i for i, ref in enumerate(refs)}
    results: list[EpisodeResult | None] = [None] * len(refs)
    requests = retries = 0
    auth: str | None = None
    pending = list(refs)
    while pending:
        done, pending = ray.wait(pending, num_returns=1)
        for ref in done:
            i = index[ref]
            path = items[i][0]
            try:
                result, n_req, n_retry = ray.get(ref)
                requests += n_req
                retries += n_retry
            except ray.exceptions.RayTaskError as e:
                cause = e.cause if isinstance(e.cause, BaseException) else e
                if isinstance(cause, RunStopped):
                    auth = auth or str(cause)
                    gate.stop.remote(str(cause))
                result = EpisodeResult(path, "failed", f"{path}: {type(cause).__name__}: {cause}")
            except ray.exceptions.RayError as e:  # worker died more often than Ray retries
                result = EpisodeResult(path, "failed", f"{path}: worker lost ({type(e).__name__})")
            results[i] = result
            if on_done is not None:
                on_done(result)
    counters = ray.get(gate.counters.remote())
    ray.kill(gate)
    if auth is not None:
        raise RunStopped(auth)
    return RayRunResult(
        [r for r in results if r is not None],
        requests,
        retries,
        counters["stopped"],
        counters["lent"],
        counters["max_out"],
    )


def execute(job: ExecutorJob, items: Items) -> Executed:
    """The `labeler.executors.base.Executor` over Ray: `run_ray` with the job's settings and
    quota; the driver's backend is closed at the end."""
    quota, plan = job.quota, job.plan
    spec = RayRunSpec(plan.cfg, plan.vlm, plan.backend_cfg, plan.cache_path, job.cache_only)
    try:
        out = run_ray(
            spec,
            items,
            address=plan.ray_address,
            rpd=quota.limit if quota is not None else None,
            quota_path=quota.path if quota is not None else None,
            quota_scope=quota.scope if quota is not None else "",
            spread_days=plan.spread_days,
        )
    except RunStopped as e:
        return Executed(fatal=str(e))
    finally:
        asyncio.run(job.backend.aclose())
    return Executed(tuple(out.results), out.requests, out.retries, stopped=out.stopped)
