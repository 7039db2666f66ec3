"""Requests-per-day quota: a persistent per-day counter and the provider's quota errors.

`DailyQuota` counts every request attempt (retries too: providers count them) in a table of
the response cache's SQLite file, keyed by backend, model and UTC day, so separate runs and
processes sharing the file draw on one count. `take()` reserves one request atomically
(an UPSERT guarded by `used < limit`); at the limit it raises `QuotaExhausted`, or with
`spread_days` sleeps until the next UTC day and goes on.

`daily_quota_reason(err)` recognises a provider's 429 that says a *per-day* quota is used
up (Gemini: a QuotaFailure whose quotaId names PerDay; OpenAI: `insufficient_quota`), which
no retry within the run can cure, unlike per-minute 429s.
"""

from __future__ import annotations

import asyncio
import json
import logging
import re
import sqlite3
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

from labeler.errors import QuotaExhausted

log = logging.getLogger("bpp.labeler")

#: Words in a 429 body that mean a daily (or billing) quota, not a per-minute rate.
_DAILY = re.compile(r"per[ _-]?day|perday|daily|insufficient_quota|requests_per_day", re.I)


def utc_now() -> datetime:
    return datetime.now(UTC)


def next_utc_day(now: datetime) -> datetime:
    """Midnight UTC after `now` (aware datetime)."""
    day = now.astimezone(UTC).date() + timedelta(days=1)
    return datetime(day.year, day.month, day.day, tzinfo=UTC)


class DailyQuota:
    """At most `limit` requests per UTC day for `scope` (e.g. "gemini/gemini-2.5-flash").

    `path`: the SQLite file (the response cache's); `now`: the clock (tests move it).
    """

    def __init__(
        self,
        path: Path,
        scope: str,
        limit: int,
        spread_days: bool = False,
        now: Callable[[], datetime] = utc_now,
    ) -> None:
        if limit < 1:
            raise ValueError("--rpd must be positive")
        self.path, self.scope, self.limit = path, scope, limit
        self.spread_days = spread_days
        self._now = now
        path.parent.mkdir(parents=True, exist_ok=True)
        self._db = sqlite3.connect(
            path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA busy_timeout=30000")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS quota (scope TEXT NOT NULL, day TEXT NOT NULL, "
            "used INTEGER NOT NULL, PRIMARY KEY (scope, day))"
        )

    def _day(self) -> str:
        return self._now().astimezone(UTC).date().isoformat()

    def used(self) -> int:
        """Requests counted today (UTC)."""
        row = self._db.execute(
            "SELECT used FROM quota WHERE scope = ? AND day = ?", (self.scope, self._day())
        ).fetchone()
        return int(row[0]) if row else 0

    def remaining(self) -> int:
        return max(0, self.limit - self.used())

    def try_take(self) -> bool:
        """Count one request if today's count is below the limit (atomic across processes)."""
        row = self._db.execute(
            "INSERT INTO quota (scope, day, used) VALUES (?, ?, 1) "
            "ON CONFLICT (scope, day) DO UPDATE SET used = used + 1 WHERE used < ? "
            "RETURNING used",
            (self.scope, self._day(), self.limit),
        ).fetchone()
        return row is not None

    async def take(self) -> None:
        """Reserve one request; at the limit wait for the next day or raise QuotaExhausted."""
        while not self.try_take():
            if not self.spread_days:
                raise QuotaExhausted(self.exhausted_message())
            now = self._now()
            wait = (next_utc_day(now) - now).total_seconds() + 1.0
            log.warning("daily quota of %d requests used up; waiting %.0f s", self.limit, wait)
            await asyncio.sleep(wait)

    def exhausted_message(self) -> str:
        return (
            f"the daily quota of {self.limit} requests ({self.scope}, --rpd) is used up for "
            f"{self._day()} (UTC); run the same command again tomorrow to label the rest, "
            "or pass --spread-days to wait"
        )

    def close(self) -> None:
        self._db.close()


def daily_quota_reason(err: BaseException) -> str | None:
    """A one-line reason if `err` (a backend's RetryableError) is a per-day quota 429.

    Backends raise their errors `from None`, which keeps the SDK exception as
    `__context__`; its body (Gemini `details`, OpenAI `body`) names the quota.
    """
    if getattr(err, "status", None) != 429:
        return None
    texts = [str(err)]
    ctx = err.__context__
    for attr in ("details", "body", "message", "code"):
        value = getattr(ctx, attr, None) if ctx is not None else None
        if value is not None:
            try:
                texts.append(json.dumps(value, default=str))
            except (TypeError, ValueError):
                texts.append(str(value))
    blob = " ".join(texts)
    if _DAILY.search(blob) is None:
        return None
    return f"{str(err).split(':', 1)[0]}: HTTP 429: the provider's daily quota is used up"
