"""The response cache: SQLite in WAL mode, JSON values, no pickle.

A key is the sha256 of everything that can change an answer: backend, model, generation
parameters, prompt text and each image's caption and bytes. Each answer is committed as it
arrives, so a killed run loses only the requests in flight and a re-run sends no request for
answered queries. Several processes may share one cache file (WAL + busy timeout).
Only parseable replies are stored: an unparseable one is asked again on the next run.

Every SQLite or OS failure surfaces as one `CacheError` naming the file: opening checks the
cache can be read *and written* (a probe row), so a bad `--cache` (a folder, a file that is
not SQLite, a read-only or full disk) is refused before any request is paid for.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import sqlite3
import stat
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from labeler.errors import CacheError
from labeler.vlm.base import VlmRequest

T = TypeVar("T")
#: Opening a new cache while another process creates it can meet a lock SQLite does not
#: wait for (switching to WAL); opening retries for this long.
OPEN_RETRY_S = 30.0


def default_cache_path() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "bpp" / "vlm_responses.sqlite"


@dataclass(frozen=True)
class CachedReply:
    """A stored reply: raw text, token usage and the original request latency, ms."""

    text: str
    tokens_in: int
    tokens_out: int
    latency_ms: float


def request_key(backend: str, model: str, params: dict[str, str], request: VlmRequest) -> str:
    """Content key of a request (hex sha256). Image bytes enter as their own sha256."""
    h = hashlib.sha256()
    head = json.dumps(
        {
            "backend": backend,
            "model": model,
            "params": sorted(params.items()),
            "prompt": request.text,
        },
        sort_keys=True,
    )
    h.update(head.encode())
    for img in request.images:
        h.update(b"\0" + img.caption.encode() + b"\0")
        h.update(hashlib.sha256(img.jpeg).digest())
    return h.hexdigest()


class ResponseCache:
    """Persistent map from request key to `CachedReply`. Raises `CacheError`, nothing else."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._db: sqlite3.Connection | None = None
        try:
            if path.exists() and not stat.S_ISREG(path.stat().st_mode):
                kind = "a folder" if path.is_dir() else "not a regular file"
                raise CacheError(f"--cache {path}: {kind}; give the path of a cache file")
            path.parent.mkdir(parents=True, exist_ok=True)
            self._retry_locked(self._open)
        except OSError as e:
            raise CacheError(f"--cache {path}: {e.strerror or e}; {self._fix}") from None
        except sqlite3.Error as e:
            self.close()
            raise CacheError(f"--cache {path}: {self._what(e)}; {self._fix}") from None

    _fix = "pass another --cache path (or --no-cache)"

    @staticmethod
    def _what(e: sqlite3.Error) -> str:
        text = str(e)
        if isinstance(e, sqlite3.DatabaseError) and "not a database" in text:
            return "not an SQLite cache file"
        return text

    def _open(self) -> None:
        # isolation_level=None: autocommit, so each put is durable on its own.
        self._db = sqlite3.connect(
            self.path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        db = self._db
        db.execute("PRAGMA busy_timeout=30000")
        db.execute("PRAGMA journal_mode=WAL")
        db.execute("PRAGMA synchronous=NORMAL")
        db.execute(
            "CREATE TABLE IF NOT EXISTS replies (key TEXT PRIMARY KEY, value TEXT NOT NULL, "
            "created REAL NOT NULL)"
        )
        # The probe: a cache that cannot be written must fail now, not after paid requests.
        db.execute("INSERT OR REPLACE INTO replies VALUES ('bpp:probe', '{}', 0)")
        db.execute("DELETE FROM replies WHERE key = 'bpp:probe'")

    def _retry_locked(self, fn: Callable[[], T]) -> T:
        deadline = time.monotonic() + OPEN_RETRY_S
        delay = 0.01
        while True:
            try:
                return fn()
            except sqlite3.OperationalError as e:
                if "locked" not in str(e) and "busy" not in str(e):
                    raise
                if time.monotonic() > deadline:
                    raise
                if self._db is not None:
                    self._db.close()
                    self._db = None
                time.sleep(delay)
                delay = min(delay * 2, 0.5)

    def _conn(self) -> sqlite3.Connection:
        if self._db is None:
            raise CacheError(f"--cache {self.path}: closed")
        return self._db

    def get(self, key: str) -> CachedReply | None:
        try:
            row = self._conn().execute("SELECT value FROM replies WHERE key = ?", (key,)).fetchone()
        except sqlite3.Error as e:
            raise CacheError(f"{self.path}: cannot read ({self._what(e)})") from None
        if row is None:
            return None
        try:
            v = json.loads(row[0])
            return CachedReply(
                str(v["text"]), int(v["tokens_in"]), int(v["tokens_out"]), float(v["latency_ms"])
            )
        except (ValueError, KeyError, TypeError):
            return None  # a damaged row is treated as a miss and overwritten

    def put(self, key: str, reply: CachedReply) -> None:
        value = json.dumps(
            {
                "text": reply.text,
                "tokens_in": reply.tokens_in,
                "tokens_out": reply.tokens_out,
                "latency_ms": reply.latency_ms,
            }
        )
        try:
            self._conn().execute(
                "INSERT OR REPLACE INTO replies (key, value, created) VALUES (?, ?, ?)",
                (key, value, time.time()),
            )
        except sqlite3.Error as e:
            raise CacheError(f"{self.path}: cannot write ({self._what(e)})") from None

    def __len__(self) -> int:
        try:
            return int(self._conn().execute("SELECT COUNT(*) FROM replies").fetchone()[0])
        except sqlite3.Error as e:
            raise CacheError(f"{self.path}: cannot read ({self._what(e)})") from None

    def close(self) -> None:
        if self._db is not None:
            with contextlib.suppress(sqlite3.Error):
                self._db.close()
            self._db = None
