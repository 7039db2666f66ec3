"""labeler.guards and the engine pieces they protect: OS errors as one line with the fix,
the query-rate bound, leases, answers kept from an incomplete sidecar, printable names."""

from __future__ import annotations

import errno
import multiprocessing
from pathlib import Path
from typing import Any

import pytest

from data_schemas import sidecar as sc
from data_schemas.errors import EpisodeError
from data_schemas.readers import open_episode
from labeler.cli import main
from labeler.guards import check_rate, os_error_line
from labeler.report import printable
from tests.episode_factory import EpisodeSpec, episode_path, write_episode

CAM = "/cam_wrist/image/compressed"


@pytest.mark.parametrize(
    ("err", "filename", "expect"),
    [
        (errno.ENOSPC, "/out/x.json", "the disk is full"),
        (errno.EROFS, "/data/x.json", "pass --out DIR"),
        (errno.EACCES, "/data/ep.mcap", "check its permissions"),
        (errno.EACCES, "/data/.bpp-sidecars.lock", "(or pass --out DIR"),
    ],
)
def test_os_errors_are_one_line_naming_the_fix(err: int, filename: str, expect: str) -> None:
    line = os_error_line(Path("/data/ep.mcap"), OSError(err, "msg", filename))
    assert line.startswith("/data/ep.mcap: msg") and expect in line and "\n" not in line
    if filename == "/data/ep.mcap":
        assert "--out" not in line  # reading the episode: --out cannot help


def test_rate_bound_follows_the_fastest_selected_camera(tmp_path: Path) -> None:
    ep = write_episode(
        episode_path(tmp_path, "ep", "mcap"), "mcap", EpisodeSpec(duration_s=3.0, camera_hz=8.0)
    )
    with open_episode(ep) as episode:
        check_rate(episode, [CAM], 8.0)
        check_rate(episode, [CAM], 9.5)  # jitter slack
        for bad in (11.0, 1e9, float("inf"), float("nan"), 0.0):
            with pytest.raises(EpisodeError):
                check_rate(episode, [CAM], bad)


def _hold(path: str, got: Any, release: Any) -> None:
    leases = sc.EpisodeLeases()
    got.put(leases.try_acquire(Path(path)))
    release.wait(10)
    leases.close()


def test_a_lease_is_held_by_one_process_and_released_when_it_ends(tmp_path: Path) -> None:
    side = tmp_path / "ep.mcap.drawer_search.keyframes.json"
    other = tmp_path / "ep2.mcap.drawer_search.keyframes.json"
    ctx = multiprocessing.get_context("fork")
    got, release = ctx.Queue(), ctx.Event()
    holder = ctx.Process(target=_hold, args=(str(side), got, release))
    holder.start()
    assert got.get(timeout=10) is True
    mine = sc.EpisodeLeases()
    try:
        assert mine.try_acquire(side) is False  # the other process has it
        assert mine.try_acquire(other) is True  # another episode in the same folder
        release.set()
        holder.join(10)
        assert mine.try_acquire(side) is True  # released with the process
    finally:
        mine.close()


def test_a_rerun_keeps_the_answers_of_an_incomplete_sidecar(tmp_path: Path) -> None:
    ep = write_episode(episode_path(tmp_path, "ep", "mcap"), "mcap", EpisodeSpec(duration_s=4.0))
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    path = sc.sidecar_path(ep, "drawer_search")
    s = sc.load(path)
    # one answer lost; the kept ones are made "yes" so a relabel from scratch would differ
    queries = tuple(
        sc.Query(q.t_ns, "unknown" if i == 2 else "yes", "YES", 1.0)
        for i, q in enumerate(s.queries)
    )
    sc.overwrite(path, sc.Sidecar(**{**s.__dict__, "queries": queries, "complete": False}))
    assert main([str(ep), "--task", "drawer_search", "-q"]) == 0
    again = sc.load(path)
    assert again.complete
    assert [q.answer for i, q in enumerate(again.queries) if i != 2] == ["yes"] * 4
    assert all(q.cached for i, q in enumerate(again.queries) if i != 2)


def test_printable_escapes_controls_and_undecodable_bytes() -> None:
    assert printable("a\x1b[31mb\nc\u202ed") == "a\\x1b[31mb\\nc\\u202ed"
    assert printable("caf\xe9 \U0001f916") == "caf\xe9 \U0001f916"  # ordinary text untouched
    assert printable(b"x\xff".decode("utf-8", "surrogateescape")) == "x\\xff"
