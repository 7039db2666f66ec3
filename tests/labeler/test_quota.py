"""`--rpd`: the persistent per-day counter, the up-front check, stopping at the quota and
resuming the next day, and per-day 429s reported as quota errors instead of retried."""

from __future__ import annotations

import asyncio
import sqlite3
from datetime import UTC, datetime, timedelta
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from labeler.cli import main
from labeler.errors import QuotaExhausted
from labeler.quota import DailyQuota, daily_quota_reason
from labeler.vlm.base import RetryableError
from tests.support.batch_servers import QuotaGeminiServer, QuotaOpenAIServer
from tests.support.vlm_servers import Fault

TASK = ["--task", "drawer_search"]


class Clock:
    def __init__(self, when: datetime) -> None:
        self.now = when

    def __call__(self) -> datetime:
        return self.now


def test_counter_is_shared_persistent_and_per_day(tmp_path) -> None:
    clock = Clock(datetime(2026, 3, 1, 23, 59, tzinfo=UTC))
    a = DailyQuota(tmp_path / "c.sqlite", "gemini/m", 3, now=clock)
    b = DailyQuota(tmp_path / "c.sqlite", "gemini/m", 3, now=clock)  # another process
    other = DailyQuota(tmp_path / "c.sqlite", "gemini/other", 3, now=clock)
    assert [a.try_take(), b.try_take(), a.try_take(), b.try_take()] == [True, True, True, False]
    assert a.used() == b.used() == 3 and a.remaining() == 0
    assert other.remaining() == 3  # each model has its own count
    with pytest.raises(QuotaExhausted, match="--spread-days"):
        asyncio.run(a.take())
    clock.now += timedelta(minutes=2)  # a new UTC day
    assert a.remaining() == 3 and a.try_take()
    for q in (a, b, other):
        q.close()


def test_spread_days_waits_for_the_next_utc_day(tmp_path, monkeypatch) -> None:
    clock = Clock(datetime(2026, 3, 1, 22, 0, tzinfo=UTC))
    waits: list[float] = []

    async def fake_sleep(s: float) -> None:
        waits.append(s)
        clock.now += timedelta(seconds=s)

    monkeypatch.setattr("labeler.quota.asyncio.sleep", fake_sleep)
    q = DailyQuota(tmp_path / "c.sqlite", "x/y", 1, spread_days=True, now=clock)

    async def two() -> None:
        await q.take()
        await q.take()

    asyncio.run(two())
    assert len(waits) == 1 and 7200 <= waits[0] <= 7202
    assert clock.now.date().isoformat() == "2026-03-02" and q.used() == 1
    q.close()


def test_quota_stops_the_run_and_the_next_day_resumes_it(make_episode, tmp_path, capsys) -> None:
    folder = tmp_path / "eps"
    folder.mkdir()
    eps = [make_episode(f"ep{i}", "mcap", folder=folder) for i in range(3)]
    cache = tmp_path / "c.sqlite"
    args = [str(folder), *TASK, "--rpd", "10", "--cache", str(cache), "--concurrency", "1", "-q"]
    assert main([*args, "--dry-run"]) == 0
    assert "quota: 21 requests to send, 10 of 10 left today (UTC): the run stops" in (
        capsys.readouterr().out
    )
    assert main(args) == 1
    err = capsys.readouterr().err
    assert "the daily quota of 10 requests (stub/ground-truth, --rpd) is used up" in err
    done = [sc.load(sc.sidecar_path(ep, "drawer_search")) for ep in eps]
    assert not all(s.complete for s in done)
    assert sum(q.answer != "unknown" for s in done for q in s.queries) == 10
    assert main(args) == 1  # same day: nothing more is sent
    assert "0 of 10 left today" in capsys.readouterr().err
    with sqlite3.connect(cache) as db:  # let a day pass
        db.execute("UPDATE quota SET day = '2000-01-01'")
    assert main(args) == 1  # 11 still to send: 10 today
    assert main(args) == 1  # nothing
    with sqlite3.connect(cache) as db:
        db.execute("UPDATE quota SET day = '2000-01-02' WHERE day != '2000-01-01'")
    assert main(args) == 0
    assert all(sc.load(sc.sidecar_path(ep, "drawer_search")).complete for ep in eps)
    with sqlite3.connect(cache) as db:
        used = [n for (n,) in db.execute("SELECT used FROM quota ORDER BY day")]
    # The stub has no cache, so an incomplete episode is asked again in full.
    assert used[:2] == [10, 10] and 1 <= used[2] < 10


@pytest.mark.parametrize("server", [QuotaGeminiServer, QuotaOpenAIServer])
def test_per_day_429_is_a_quota_error_not_retried(
    server, make_episode, tmp_path, monkeypatch, capsys
) -> None:
    monkeypatch.setenv("GEMINI_API_KEY", "gk")
    ep = make_episode("ep", "mcap")
    with server(faults=lambda i, r: Fault.http(429, retry_after="0")) as srv:
        vlm = ["--vlm", "gemini"] if server is QuotaGeminiServer else ["--vlm", "openai"]
        argv = [str(ep), *TASK, *vlm, "--model", "m", "--base-url", srv.url, "-q"]
        argv += ["--cache", str(tmp_path / "c.sqlite"), "--concurrency", "2"]
        assert main(argv) == 1
        assert srv.request_count <= 2  # the requests in flight, then nothing more
    err = capsys.readouterr().err
    assert "daily quota is used up" in err and "7 unanswered" in err


def test_per_minute_429_is_not_a_quota_error() -> None:
    plain = RetryableError("gemini: HTTP 429: RESOURCE_EXHAUSTED Resource exhausted", status=429)
    assert daily_quota_reason(plain) is None
    daily = RetryableError("openai: HTTP 429: insufficient_quota", status=429)
    assert daily_quota_reason(daily) is not None
    assert daily_quota_reason(RetryableError("HTTP 503: per day", status=503)) is None


def test_quota_file_path_is_the_cache(tmp_path: Path) -> None:
    q = DailyQuota(tmp_path / "sub" / "c.sqlite", "a/b", 2)
    assert q.try_take() and (tmp_path / "sub" / "c.sqlite").exists()
    q.close()
