"""Frames at a time: newest at or before, cached, shared between sessions."""

from __future__ import annotations

from pathlib import Path

from tests.support.review_episodes import CAMERAS, SEC, write_episode
from viewer.frames import LRU, EpisodePool


def test_lru_keeps_the_most_recently_used():
    c = LRU(2)
    c.put(("a", 1), b"1")
    c.put(("a", 2), b"2")
    assert c.get(("a", 1)) == b"1"
    c.put(("a", 3), b"3")
    assert c.get(("a", 2)) is None and c.get(("a", 1)) == b"1" and len(c) == 2


def test_frames_before_the_first_are_none_and_repeats_hit_the_cache(tmp_path: Path):
    ep = write_episode(tmp_path / "ep.mcap", 2.0)
    pool = EpisodePool(max_open=1)
    src = pool.acquire(ep)
    assert [f.jpeg for f in src.frames_at(SEC - 1)] == [None, None]  # before any frame
    first = src.frames_at(SEC + 150_000_000)
    assert [f.topic for f in first] == sorted(CAMERAS)
    assert all(f.t_ns == SEC + 100_000_000 for f in first)
    hits = src.cache.hits
    again = src.frames_at(SEC + 199_000_000)  # same frames: newest at or before
    assert again == first and src.cache.hits == hits + 2
    assert pool.acquire(ep) is src  # a second session shares the open episode
    pool.release(ep)
    pool.release(ep)
    other = write_episode(tmp_path / "other.mcap", 1.0)
    pool.acquire(other)
    assert ep not in pool._open  # unused episodes are closed past max_open
