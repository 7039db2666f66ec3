"""The SQLite response cache."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from labeler.cache import CachedReply, ResponseCache, request_key
from labeler.vlm.base import ImagePart, VlmRequest


def req(
    jpeg: bytes = b"\xff\xd8abc", prompt: str = "Is it open?", strict: bool = False
) -> VlmRequest:
    return VlmRequest(prompt, (ImagePart("/cam_wrist", "current", jpeg, 0),), "ep", 0, strict)


def test_key_changes_with_everything_that_changes_an_answer() -> None:
    base = request_key("gemini", "m", {"temperature": "0"}, req())
    assert base == request_key("gemini", "m", {"temperature": "0"}, req())
    variants = [
        request_key("openai", "m", {"temperature": "0"}, req()),
        request_key("gemini", "m2", {"temperature": "0"}, req()),
        request_key("gemini", "m", {"temperature": "1"}, req()),
        request_key("gemini", "m", {"temperature": "0"}, req(prompt="Other?")),
        request_key("gemini", "m", {"temperature": "0"}, req(jpeg=b"\xff\xd8abd")),
        request_key("gemini", "m", {"temperature": "0"}, req(strict=True)),
    ]
    assert len({base, *variants}) == 7
    # the episode and query time do not enter the key: identical images give identical answers
    other = VlmRequest("Is it open?", req().images, "other-episode", 99)
    assert request_key("gemini", "m", {"temperature": "0"}, other) == base


def test_put_get_persist_across_connections(tmp_path: Path) -> None:
    path = tmp_path / "c.sqlite"
    c = ResponseCache(path)
    c.put("k", CachedReply("YES", 10, 1, 350.0))
    c.close()
    c2 = ResponseCache(path)
    assert c2.get("k") == CachedReply("YES", 10, 1, 350.0)
    assert c2.get("missing") is None
    assert len(c2) == 1
    mode = sqlite3.connect(path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"


def test_damaged_rows_are_misses(tmp_path: Path) -> None:
    path = tmp_path / "c.sqlite"
    c = ResponseCache(path)
    c._db.execute("INSERT INTO replies VALUES ('k', 'not json', 0)")
    assert c.get("k") is None
    c.put("k", CachedReply("NO", 0, 0, 1.0))
    assert c.get("k") is not None and c.get("k").text == "NO"  # type: ignore[union-attr]
