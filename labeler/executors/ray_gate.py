"""One request budget for a whole Ray cluster: an actor that lends request slots.

`GateActor` holds the run's in-flight limit, requests-per-minute spacing and daily quota;
each worker's engine gets a `RayGate` whose `slot()` borrows a lease from the actor for the
length of one request attempt. A lease whose holder died with the request in flight is
taken back: at once when the holder ran on the actor's node and its process is gone, else
once it is `lease_s` old (the engine cuts every request before then), so a killed worker
cannot shrink the budget.
The actor is pinned to the driver's node: the quota counter lives in the driver's cache file.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import os
import time
from collections.abc import AsyncIterator
from pathlib import Path
from typing import Any

from labeler.errors import QuotaExhausted
from labeler.limits import RateLimiter
from labeler.quota import DailyQuota


class GateState:
    """The budget itself (plain Python, so it is testable without Ray)."""

    def __init__(
        self,
        concurrency: int,
        rpm: float | None,
        lease_s: float,
        quota_path: Path | None = None,
        quota_scope: str = "",
        rpd: int | None = None,
        spread_days: bool = False,
        node_id: str = "",
    ) -> None:
        self.concurrency = max(1, concurrency)
        self.lease_s = lease_s
        self._limiter = RateLimiter(rpm)
        self._quota = (
            DailyQuota(quota_path, quota_scope, rpd, spread_days)
            if quota_path is not None and rpd is not None
            else None
        )
        self._sem: asyncio.Semaphore | None = None
        self._ids = itertools.count(1)
        self.node_id = node_id
        #: lease id -> (monotonic time it was lent, holder node id, holder pid)
        self._leases: dict[int, tuple[float, str, int]] = {}
        self.stopped: str | None = None
        self.lent = 0
        self.max_out = 0

    def _reclaim(self) -> None:
        now = time.monotonic()
        for lease, (t, node, pid) in list(self._leases.items()):
            if now - t > self.lease_s or (node == self.node_id and not _alive(pid)):
                self.release(lease)

    async def acquire(self, node: str = "", pid: int = 0) -> tuple[int, str | None]:
        """(lease id, None), or (0, reason) once the run was stopped by the quota.

        `node`, `pid`: the holder (Ray node id, process id), to notice its death early.
        """
        if self.stopped is not None:
            return 0, self.stopped
        if self._sem is None:
            self._sem = asyncio.Semaphore(self.concurrency)
        self._reclaim()
        while True:
            try:
                await asyncio.wait_for(self._sem.acquire(), timeout=1.0)
                break
            except TimeoutError:
                self._reclaim()  # a dead worker's leases come back here
        try:
            if self.stopped is not None:
                raise QuotaExhausted(self.stopped)
            if self._quota is not None:
                await self._quota.take()
            await self._limiter.acquire()
        except QuotaExhausted as e:
            self._sem.release()
            self.stopped = str(e)
            return 0, self.stopped
        lease = next(self._ids)
        self._leases[lease] = (time.monotonic(), node, pid)
        self.lent += 1
        self.max_out = max(self.max_out, len(self._leases))
        return lease, None

    def release(self, lease: int) -> None:
        if self._leases.pop(lease, None) is not None and self._sem is not None:
            self._sem.release()

    def stop(self, reason: str) -> None:
        if self.stopped is None:
            self.stopped = reason

    def counters(self) -> dict[str, Any]:
        return {"lent": self.lent, "max_out": self.max_out, "stopped": self.stopped}


class GateActorImpl:
    """The actor's methods (made a Ray actor by `gate_actor_class`)."""

    def __init__(self, **kwargs: Any) -> None:
        self._state = GateState(**kwargs)

    async def acquire(self, node: str, pid: int) -> tuple[int, str | None]:
        return await self._state.acquire(node, pid)

    def release(self, lease: int) -> None:
        self._state.release(lease)

    def stop(self, reason: str) -> None:
        self._state.stop(reason)

    def stopped(self) -> str | None:
        return self._state.stopped

    def counters(self) -> dict[str, Any]:
        return self._state.counters()


def gate_actor_class() -> Any:
    """`GateActorImpl` as a Ray actor class, made on demand (importing this needs no Ray)."""
    import ray

    remote: Any = ray.remote
    return remote(num_cpus=0, max_concurrency=100_000)(GateActorImpl)


class RayGate:
    """The engine's gate inside a Ray worker: borrows each slot from a `GateActor`."""

    def __init__(self, actor: Any, node_id: str = "") -> None:
        self._actor = actor
        self._node = node_id

    @contextlib.asynccontextmanager
    async def slot(self) -> AsyncIterator[None]:
        lease, stopped = await self._actor.acquire.remote(self._node, os.getpid())
        if stopped is not None:
            raise QuotaExhausted(stopped)
        try:
            yield
        finally:
            self._actor.release.remote(lease)


def _alive(pid: int) -> bool:
    if pid <= 0:
        return True  # unknown holder: only the age limit applies
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie (killed, not yet reaped) still answers signal 0.
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            return f.read().split(b") ", 1)[1][:1] != b"Z"
    except (OSError, IndexError):
        return True
