"""Reliability rows 14 and 15: a forced relabel never loses a human review; a cache that
cannot be used is refused before anything is paid for, and one that fails mid-run stops the
run cleanly with every paid answer still written."""

from __future__ import annotations

import asyncio
import multiprocessing
import sqlite3
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import pytest

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler.cache import ResponseCache
from labeler.cli import main
from labeler.engine import Labeler
from labeler.errors import CacheError
from labeler.records import LabelConfig
from labeler.vlm import make_backend
from labeler.vlm.base import BackendConfig
from tests.reliability.helpers import TASK, answered, fill, make_eps, openai_args, tmpfs
from tests.support.vlm_servers import FakeOpenAIServer
from viewer import edits

# ---------------------------------------------------------------- row 14


def test_row14_forced_relabel_keeps_human_reviews_and_advice_targets_the_broken_file(
    tmp_path: Path, capsys, record_figure
) -> None:
    root = tmp_path / "eps"
    eps = make_eps(root, 3)
    assert main([str(root), "--task", TASK, "-q"]) == 0
    reviewed, broken = (sc.sidecar_path(e, TASK) for e in eps[:2])
    # a person adds a keyframe and accepts ep00; ep01's sidecar gets damaged by hand
    s = sc.load(reviewed)
    human_t = s.queries[1].t_ns
    now = datetime(2026, 1, 1, tzinfo=UTC)
    s2 = edits.accept(edits.add_keyframe(s, human_t, lambda t: 7, now), now)
    sc.save(reviewed, s2, s.review.revision)
    s2 = sc.load(reviewed)
    assert any(k.source == "human" for k in s2.keyframes)
    broken.write_text('{"schema": "bpp.keyframes/1", oops')
    capsys.readouterr()

    assert main([str(root), "--task", TASK, "-q"]) == 1
    err = capsys.readouterr().err
    advice = [line for line in err.splitlines() if str(broken) in line]
    assert len(advice) == 1 and "(or pass --force)" not in err
    assert f"on {eps[1]} alone with --force" in advice[0]
    assert sc.load(reviewed) == s2  # the review is untouched without --force

    assert main([str(root), "--task", TASK, "-q", "--force"]) == 0
    out = capsys.readouterr().out
    relabeled = sc.load(reviewed)
    backup = sc.backup_path(reviewed, s2.review.revision)
    kept = sc.load(backup)
    dropped = [e for e in relabeled.review.history if e.op == "relabel_dropped"]
    assert relabeled.review.status == "unreviewed"
    assert kept == s2 and any(k.source == "human" and k.t_ns == human_t for k in kept.keyframes)
    assert {(e.t_ns, e.step) for e in dropped} == {(k.t_ns, k.step) for k in s2.keyframes}
    assert relabeled.review.history[: len(s2.review.history)] == s2.review.history
    broken_kept = sc.backup_path(broken, None)
    assert broken_kept.read_text() == '{"schema": "bpp.keyframes/1", oops'
    assert sc.load(broken).complete
    assert "reviews replaced: 1 " in out
    record_figure(
        14,
        "bpp-label --force on a folder with 1 human-edited and 1 damaged sidecar",
        f"advice names only the damaged file (1 line, no folder-wide --force); the review "
        f"is kept: {backup.name} equals the reviewed file (human keyframe included), "
        f"{len(dropped)} replaced keyframes listed in review.history, the damaged file kept "
        "as .unreadable.bak; summary says 'reviews replaced: 1'",
    )


# ---------------------------------------------------------------- row 15


def _no_request_cases(tmp_path: Path) -> list[tuple[str, Path]]:
    folder = tmp_path / "cache_is_a_folder"
    folder.mkdir()
    junk = tmp_path / "not_sqlite.sqlite"
    junk.write_bytes(b"this is not a database\n" * 200)
    parent_is_file = tmp_path / "plain_file"
    parent_is_file.write_text("x")
    return [
        ("a folder", folder),
        ("a non-SQLite file", junk),
        ("under a file", parent_is_file / "c.sqlite"),
    ]


def test_row15_unusable_caches_are_refused_before_any_request(
    tmp_path: Path, capfd, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 2)
    cases = _no_request_cases(tmp_path)
    results = []
    with FakeOpenAIServer() as srv:
        with tmpfs(256) as small:
            fill(small)
            cases.append(("on a full disk", small / "c.sqlite"))
            with tmpfs(256, read_only=True) as ro:
                cases.append(("on a read-only disk", ro / "c.sqlite"))
                for what, cache in cases:
                    rc = main([str(eps[0].parent), *openai_args(srv.url, cache)])
                    err = capfd.readouterr().err
                    lines = err.strip().splitlines()
                    results.append((what, rc, len(lines), "Traceback" in err))
                    assert rc == 2, (what, err)
                    assert len(lines) == 1 and "--cache" in lines[0], (what, err)
                    assert "Traceback" not in err
        assert srv.request_count == 0
    assert answered(eps) == 0
    record_figure(
        15,
        "unusable --cache (folder, non-SQLite file, under a file, full disk, read-only disk)",
        f"{len(results)}/{len(results)} refused before sending: exit 2, one line naming "
        "--cache and the fix, 0 tracebacks, 0 requests",
    )


def _label_with(cache: ResponseCache, eps: list[Path], url: str) -> tuple[Labeler, list]:
    task = get_task(TASK)
    backend = make_backend("openai", BackendConfig(model="fake", base_url=url, api_key="k"))
    cfg = LabelConfig(task=task, rate_hz=task.rate_hz, concurrency=4, episode_window=4)
    labeler = Labeler(cfg, backend, cache)

    async def go() -> list:
        try:
            return await labeler.run([(e, e.parent) for e in eps])
        finally:
            await backend.aclose()

    return labeler, asyncio.run(go())


def test_row15_cache_filling_up_mid_run_stops_cleanly_and_keeps_every_paid_answer(
    tmp_path: Path, capfd, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 12)  # 48 queries, every request distinct
    path = tmp_path / "c.sqlite"
    cache = ResponseCache(path)
    pages = cache._conn().execute("PRAGMA page_count").fetchone()[0]
    # a real SQLITE_FULL ("database or disk is full") after about a page of replies
    cache._conn().execute(f"PRAGMA max_page_count={pages + 1}")
    with FakeOpenAIServer(latency_s=0.02) as srv:
        labeler, results = _label_with(cache, eps, srv.url)
        cache.close()
        paid = srv.request_count
        kept = answered(eps)
        err = capfd.readouterr().err
        assert labeler.stopped is not None and "response cache failed" in labeler.stopped
        assert "database or disk is full" in labeler.stopped
        assert 0 < paid < 48  # it stopped sending
        assert kept == paid  # every answer paid for is in a sidecar
        assert "never retrieved" not in err and "Traceback" not in err
        assert not any("internal error" in r.message for r in results)
        # a re-run with a working cache asks exactly what is still unknown
        srv.reset_counters()
        rc = main([str(eps[0].parent), *openai_args(srv.url, tmp_path / "fresh.sqlite")])
        assert rc == 0
        assert srv.request_count == 48 - kept
    record_figure(
        15,
        "cache full mid-run (SQLITE_FULL), 12 episodes x 4 queries",
        f"stopped after {paid} requests: {kept}/{paid} paid answers written to sidecars, "
        "0 'Task exception was never retrieved', 0 internal errors; the re-run sent exactly "
        f"the {48 - kept} still unknown",
    )


def _open_and_put(path: str, barrier: Any, errors: Any) -> None:
    barrier.wait(10)
    try:
        c = ResponseCache(Path(path))
        c.close()
    except (CacheError, sqlite3.Error) as e:
        errors.put(str(e))


def test_row15_two_runs_creating_one_new_cache_never_see_database_is_locked(
    tmp_path: Path, record_figure
) -> None:
    ctx = multiprocessing.get_context("fork")
    errors = ctx.Queue()
    rounds = 40
    for i in range(rounds):
        barrier = ctx.Barrier(3)
        path = str(tmp_path / f"new_{i}.sqlite")
        procs = [ctx.Process(target=_open_and_put, args=(path, barrier, errors)) for _ in range(3)]
        for p in procs:
            p.start()
        for p in procs:
            p.join(30)
            assert p.exitcode == 0
    seen = []
    while not errors.empty():
        seen.append(errors.get())
    assert seen == []
    record_figure(
        15,
        "3 processes creating one new cache at once",
        f"{rounds * 3}/{rounds * 3} opens succeeded ({rounds} rounds); 0 'database is locked' "
        "(the cache before this fix: 3 of 120)",
    )


@pytest.mark.parametrize("op", ["get", "put"])
def test_cache_errors_are_one_cache_error(tmp_path: Path, op: str) -> None:
    from labeler.cache import CachedReply

    c = ResponseCache(tmp_path / "c.sqlite")
    c.close()
    with pytest.raises(CacheError):
        c.get("k") if op == "get" else c.put("k", CachedReply("YES", 1, 1, 1.0))
