"""The gate every VLM request passes: one in-flight limit, one rate limit, one daily quota.

The engine asks its gate (`labeler.executors.base.Gate`) for a slot around each request
attempt. `LocalGate` holds the budget in this process (an asyncio semaphore, a
`RateLimiter` and an optional `labeler.quota.DailyQuota`); the Ray executor plugs in a gate
that borrows slots from one actor, so every worker of a cluster draws on the same budget.
"""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from typing import TYPE_CHECKING

from labeler.limits import RateLimiter

if TYPE_CHECKING:
    from labeler.quota import DailyQuota


class LocalGate:
    """`concurrency` requests in flight, `rpm` starts per minute, `quota` per UTC day."""

    def __init__(
        self, concurrency: int, rpm: float | None = None, quota: DailyQuota | None = None
    ) -> None:
        self.concurrency = max(1, concurrency)
        self._sem: asyncio.Semaphore | None = None
        self._limiter = RateLimiter(rpm)
        self.quota = quota

    @contextlib.asynccontextmanager
    async def slot(self) -> AsyncIterator[None]:
        # Made on first use so the semaphore binds to the loop that runs the requests.
        if self._sem is None:
            self._sem = asyncio.Semaphore(self.concurrency)
        async with self._sem:
            if self.quota is not None:
                await self.quota.take()
            await self._limiter.acquire()
            yield
