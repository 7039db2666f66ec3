"""Backoff and the requests-per-minute limiter."""

from __future__ import annotations

import asyncio
import random
import time

from hypothesis import given
from hypothesis import strategies as st

from labeler.limits import RateLimiter, backoff_s


@given(st.integers(0, 30), st.integers(0, 2**32))
def test_backoff_is_full_jitter_within_the_cap(attempt: int, seed: int) -> None:
    d = backoff_s(attempt, random.Random(seed), base_s=0.5, cap_s=30.0)
    assert 0.0 <= d <= min(30.0, 0.5 * 2**attempt)


def test_retry_after_is_a_floor_with_jitter_on_top() -> None:
    rng = random.Random(0)
    waits = [backoff_s(2, rng, retry_after_s=3.0) for _ in range(200)]
    assert min(waits) >= 3.0 and max(waits) <= 5.0
    assert len({round(w, 3) for w in waits}) > 150  # not lockstep


def test_rate_limiter_spaces_request_starts() -> None:
    async def main() -> tuple[float, list[float]]:
        lim = RateLimiter(rpm=1200)  # one every 50 ms
        starts: list[float] = []

        async def one() -> None:
            await lim.acquire()
            starts.append(time.monotonic())

        t0 = time.monotonic()
        await asyncio.gather(*(one() for _ in range(6)))
        return t0, starts

    t0, starts = asyncio.run(main())
    # The k-th start never comes before its slot, k x 50 ms after the first call (a late
    # wake-up may shrink one gap, but never lets a request start early).
    for k, t in enumerate(sorted(starts)):
        assert t - t0 >= k * 0.05 - 0.002


def test_no_limit_never_sleeps(monkeypatch) -> None:
    async def no_sleep(_: float) -> None:
        raise AssertionError("slept without a limit")

    monkeypatch.setattr(asyncio, "sleep", no_sleep)
    lim = RateLimiter(None)

    async def main() -> None:
        for _ in range(100):
            await lim.acquire()

    asyncio.run(main())
