"""Sessions: frames at the slider time in every format, nearest query, CAS saves."""

from __future__ import annotations

from pathlib import Path

import pytest

from data_schemas.readers import open_episode
from data_schemas.sidecar import load, overwrite, save, sidecar_path
from tests.episode_factory import FORMATS, Format
from tests.support.review_episodes import CAMERAS, SEC, TASK, make_sidecar, write_labeled
from viewer.catalog import Catalog
from viewer.frames import EpisodePool
from viewer.session import Session


def _session(root: Path) -> Session:
    return Session(Catalog([root], TASK), EpisodePool())


@pytest.mark.parametrize(
    ("fmt", "image_format"),
    [*((f, "jpeg") for f in FORMATS), ("mcap", "png"), ("mcap", "rgb8"), ("mcap", "mono8")],
)
def test_every_format_shows_each_camera_at_or_before_the_slider(
    make_episode, fmt: Format, image_format: str, tmp_path: Path
):
    root = tmp_path / "eps"
    root.mkdir()
    ep = make_episode("ep", fmt, folder=root, duration_s=2.0, image_format=image_format)
    s = _session(root)
    (entry,) = s.catalog.entries
    s.open(entry)
    cams = s.source.cameras
    assert len(cams) == 2
    s.seek(s.start_ns + 1_050_000_000)  # cameras at 10 Hz: frames at 1.0 s, newest at or before
    frames = s.frames()
    assert [f.topic for f in frames] == cams
    assert all(f.t_ns == s.start_ns + SEC for f in frames)
    assert all(f.jpeg is not None and f.jpeg[:2] == b"\xff\xd8" for f in frames)
    if image_format == "jpeg":  # recorded JPEG goes out byte for byte
        with open_episode(ep) as e:
            recorded = e.frames(cams[0], [frames[0].t_ns])[frames[0].t_ns].data
        assert frames[0].jpeg == recorded
    assert s.edit("add").kind == "refused"  # no sidecar yet: never created by the viewer
    assert not entry.sidecar.exists()
    save(entry.sidecar, make_sidecar(s.start_ns, s.end_ns, "nyn", cameras=(cams[0],)), None)
    s.reload()
    assert s.edit("add").kind == "saved"
    assert [k.source for k in load(entry.sidecar).keyframes] == ["vlm", "human"]
    s.close()


def test_nearest_query_recomputes_the_images_it_sent(tmp_path: Path):
    write_labeled(tmp_path, "ep.mcap", answers="nnyynn")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    s.seek(s.start_ns + 2 * SEC + 400_000_000)
    qv = s.nearest_query()
    assert qv is not None and qv.index == 2
    assert qv.query.answer == "yes" and qv.query.latency_ms == 102.0
    assert qv.previous_t_ns == s.start_ns + SEC
    ((cam, prev, cur),) = qv.images
    assert cam == CAMERAS[1]
    assert prev is not None and prev.t_ns == s.start_ns + SEC
    assert cur.t_ns == s.start_ns + 2 * SEC
    assert prev.jpeg != cur.jpeg
    s.seek(s.start_ns)
    first = s.nearest_query()
    assert first is not None and first.previous_t_ns is None and first.images[0][1] is None


def test_each_save_bumps_revision_and_records_history(tmp_path: Path):
    _, sc_path = write_labeled(tmp_path, "ep.mcap")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    s.seek(s.start_ns + 500_000_000)
    for i, op in enumerate(["add", "delete", "nudge_forward", "nudge_back", "accept"], 1):
        out = s.edit(op)  # type: ignore[arg-type]
        assert out.kind == "saved", out.message
        sc = load(sc_path)
        assert sc.review.revision == i
        assert sc.review.history[-1].revision == i
        assert len(sc.review.history) == i
    assert load(sc_path).review.status == "accepted"
    assert [e.op for e in load(sc_path).review.history] == [
        "add",
        "delete",
        "nudge",
        "nudge",
        "accept",
    ]


def test_a_save_from_another_tab_makes_this_save_conflict_and_reload(tmp_path: Path):
    _, sc_path = write_labeled(tmp_path, "ep.mcap")
    pool = EpisodePool()
    cat = Catalog([tmp_path], TASK)
    a, b = Session(cat, pool), Session(cat, pool)
    a.open(cat.entries[0])
    b.open(cat.entries[0])
    assert a.source is b.source  # one open episode shared by both tabs
    a.seek(a.start_ns + SEC)
    assert a.edit("add").kind == "saved"
    b.seek(b.start_ns + 4 * SEC)
    out = b.edit("add")
    assert out.kind == "conflict"
    assert "nothing was overwritten" in out.message
    on_disk = load(sc_path)
    assert [k.t_ns for k in on_disk.keyframes] == [a.start_ns + SEC, a.start_ns + 2 * SEC]
    assert b.sidecar == on_disk  # b now shows the new state
    assert b.edit("add").kind == "saved"  # and can edit it
    assert len(load(sc_path).keyframes) == 3


def test_labeler_overwrite_between_load_and_click_is_not_overwritten(tmp_path: Path):
    ep, sc_path = write_labeled(tmp_path, "ep.mcap")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    relabeled = make_sidecar(s.start_ns, s.end_ns, "yyyyyy")
    written = overwrite(sc_path, relabeled)
    assert s.edit("accept").kind == "conflict"
    assert load(sc_path) == written
    assert sidecar_path(ep, TASK) == sc_path


def test_a_changed_episode_file_is_flagged_stale(tmp_path: Path):
    ep, _ = write_labeled(tmp_path, "ep.mcap")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    s.hash_episode()
    assert not s.stale
    with open(ep, "ab") as f:  # the recording was replaced or appended to after labeling
        f.write(b"\0")
    s.open(s.catalog.entries[0])
    assert not s.stale  # unknown until hashed
    s.hash_episode()
    assert s.stale


def test_undo_saves_each_step_back_as_a_new_revision(tmp_path: Path):
    _, sc_path = write_labeled(tmp_path, "ep.mcap")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    original = load(sc_path)
    assert s.undo().kind == "refused"  # nothing done yet
    assert not s.can_undo()
    s.seek(s.start_ns + 500_000_000)
    assert s.edit("add").kind == "saved"
    assert s.edit("accept").kind == "saved"
    assert s.can_undo()
    out = s.edit("undo")
    assert out.kind == "saved", out.message
    assert "undid the acceptance" in out.message
    sc = load(sc_path)
    assert sc.review.revision == 3
    assert sc.review.status == "edited"
    assert len(sc.keyframes) == 2
    out = s.undo()
    assert out.kind == "saved" and "undid add at 0.50 s" in out.message
    sc = load(sc_path)
    assert sc.review.revision == 4
    assert (sc.keyframes, sc.review.status) == (original.keyframes, "unreviewed")
    assert [e.op for e in sc.review.history] == ["add", "accept", "undo", "undo"]
    assert [e.revision for e in sc.review.history] == [1, 2, 3, 4]
    assert s.undo().kind == "refused"  # both undone


def test_undo_after_another_tab_saved_conflicts_and_keeps_their_edit(tmp_path: Path):
    _, sc_path = write_labeled(tmp_path, "ep.mcap")
    pool = EpisodePool()
    cat = Catalog([tmp_path], TASK)
    a, b = Session(cat, pool), Session(cat, pool)
    a.open(cat.entries[0])
    a.seek(a.start_ns + SEC)
    assert a.edit("add").kind == "saved"
    b.open(cat.entries[0])
    assert b.edit("accept").kind == "saved"
    theirs = load(sc_path)
    out = a.undo()
    assert out.kind == "conflict"
    assert "nothing was overwritten" in out.message
    assert load(sc_path) == theirs
    assert a.sidecar == theirs  # a shows what is on disk now
    assert not a.can_undo()  # and has nothing of its own left to undo there
    assert a.undo().kind == "refused"
    assert load(sc_path) == theirs


def test_undo_is_refused_once_the_tab_reloaded_another_version(tmp_path: Path):
    _, sc_path = write_labeled(tmp_path, "ep.mcap")
    s = _session(tmp_path)
    s.open(s.catalog.entries[0])
    s.seek(s.start_ns + SEC)
    assert s.edit("add").kind == "saved"
    overwrite(sc_path, make_sidecar(s.start_ns, s.end_ns, "yyyyyy"))
    written = load(sc_path)
    s.open(s.catalog.entries[0])  # shows the relabeled file now
    out = s.undo()
    assert out.kind == "refused" and "reloaded" in out.message
    assert load(sc_path) == written
