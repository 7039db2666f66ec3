"""Request pacing: a requests-per-minute limiter and capped full-jitter backoff."""

from __future__ import annotations

import asyncio
import random
import time


class RateLimiter:
    """At most `rpm` request starts per minute, spaced evenly (no bursts past the limit).

    Each `acquire` reserves the next free slot, so concurrent callers are served in order.
    """

    def __init__(self, rpm: float | None, clock: object = time.monotonic) -> None:
        self.interval = 60.0 / rpm if rpm else 0.0
        self._next = 0.0
        self._clock = clock

    async def acquire(self) -> None:
        if self.interval <= 0:
            return
        now = time.monotonic()
        slot = max(now, self._next)
        self._next = slot + self.interval
        if slot > now:
            await asyncio.sleep(slot - now)


def backoff_s(
    attempt: int,
    rng: random.Random,
    base_s: float = 0.5,
    cap_s: float = 30.0,
    retry_after_s: float | None = None,
) -> float:
    """Seconds to wait before retry number `attempt` (0-based).

    Full jitter: uniform(0, min(cap, base * 2**attempt)), so clients that failed together do
    not retry together. A server's Retry-After is a floor: the jitter is added on top of it.
    """
    jitter = rng.uniform(0.0, min(cap_s, base_s * (2.0**attempt)))
    if retry_after_s is not None and retry_after_s > 0:
        return min(retry_after_s, 300.0) + jitter
    return jitter
