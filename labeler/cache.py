"""The response cache: SQLite in WAL mode, JSON values, no pickle.

A key is the sha256 of everything that can change an answer: backend, model, generation
parameters, prompt text and each image's caption and bytes. Each answer is committed as it
arrives, so a killed run loses only the requests in flight and a re-run sends no request for
answered queries. Several processes may share one cache file (WAL + busy timeout).
Only parseable replies are stored: an unparseable one is asked again on the next run.
"""

from __future__ import annotations

import hashlib
import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path

from labeler.vlm.base import VlmRequest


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
    """Persistent map from request key to `CachedReply`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: autocommit, so each put is durable on its own.
        self._db = sqlite3.connect(
            path, timeout=30.0, isolation_level=None, check_same_thread=False
        )
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=NORMAL")
        self._db.execute("PRAGMA busy_timeout=30000")
        self._db.execute(
            "CREATE TABLE IF NOT EXISTS replies (key TEXT PRIMARY KEY, value TEXT NOT NULL, "
            "created REAL NOT NULL)"
        )

    def get(self, key: str) -> CachedReply | None:
        row = self._db.execute("SELECT value FROM replies WHERE key = ?", (key,)).fetchone()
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
        self._db.execute(
            "INSERT OR REPLACE INTO replies (key, value, created) VALUES (?, ?, ?)",
            (key, value, time.time()),
        )

    def __len__(self) -> int:
        return int(self._db.execute("SELECT COUNT(*) FROM replies").fetchone()[0])

    def close(self) -> None:
        self._db.close()
