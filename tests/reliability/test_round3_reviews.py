"""Reliability rows 24-26: reviews are never lost to a sidecar deleted and labeled again
(a save compares what was loaded, not a revision number that starts again at 0), to a
backup name used twice, or to a review app that stalls with many long episodes and tabs."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from data_schemas.tasks import get_task
from labeler.cli import main
from labeler.plan import EpisodePlan
from labeler.writing import write_sidecar
from tests.reliability.helpers import TASK, make_eps
from viewer import edits
from viewer.catalog import Catalog
from viewer.frames import EpisodePool
from viewer.session import Session

NOW = datetime(2026, 1, 1, tzinfo=UTC)

# ---------------------------------------------------------------- row 24


def test_row24_a_save_over_a_deleted_and_relabeled_sidecar_conflicts(
    tmp_path: Path, record_figure
) -> None:
    root = tmp_path / "eps"
    (ep,) = make_eps(root, 1)
    path = sc.sidecar_path(ep, TASK)
    assert main([str(root), "--task", TASK, "-q"]) == 0  # 1 Hz labels, revision 0
    cat = Catalog([root], TASK)
    tab = Session(cat, EpisodePool())
    tab.open(cat.entries[0])  # a browser tab shows revision 0
    one_hz = tab.sidecar
    assert one_hz is not None and one_hz.review.revision == 0
    labeler_saw = sc.load(path)  # what a labeling run loaded at the same time

    path.unlink()  # in a terminal: delete the sidecar and label again at 2 Hz
    assert main([str(root), "--task", TASK, "-q", "--rate", "2"]) == 0
    two_hz = sc.load(path)
    assert two_hz.review.revision == 0 and two_hz.detector.rate_hz == 2.0

    outcome = tab.edit("accept")  # the reviewer clicks Accept on the old 1 Hz labels
    after_tab = sc.load(path)
    # The labeling run that loaded the 1 Hz file writes next (the labeler's own rule).
    plan = EpisodePlan(
        cameras=labeler_saw.detector.cameras,
        times_ns=tuple(q.t_ns for q in labeler_saw.queries),
        steps=tuple(k for k, _ in enumerate(labeler_saw.queries)),
        requests=(),
        frames_fetched=0,
    )
    res = write_sidecar(
        ep,
        path,
        labeler_saw,
        plan,
        labeler_saw.queries,
        labeler_saw.detector,
        labeler_saw.episode,
        0,
        get_task(TASK),
        force=False,
    )
    after_labeler = sc.load(path)
    record_figure(
        24,
        "a tab opens revision 0; the sidecar is deleted and labeled again at 2 Hz (revision "
        "0 again); the tab clicks Accept, then a labeling run that loaded the old file writes",
        f"tab: {outcome.kind} ({outcome.message!r}); labeler: {res.status}; disk keeps the "
        f"2 Hz labels ({after_labeler.detector.rate_hz:g} Hz, "
        f"{after_labeler.review.status}, revision {after_labeler.review.revision})",
        outcome.kind == "conflict" and res.status == "conflict" and after_labeler == two_hz,
    )
    assert outcome.kind == "conflict", outcome
    assert "relabeled since this tab loaded it" in outcome.message
    assert after_tab == two_hz  # the newer labels are not replaced by the tab's old ones
    assert tab.sidecar == two_hz  # the tab now shows what is on disk
    assert res.status == "conflict" and "relabeled" in res.message
    assert after_labeler == two_hz
    assert tab.edit("accept").kind == "saved"  # on the reloaded state the click works
    assert sc.load(path).detector.rate_hz == 2.0


def test_row24_conflict_messages_say_what_happened_without_placeholder_revisions(
    tmp_path: Path, record_figure
) -> None:
    root = tmp_path / "eps"
    (ep,) = make_eps(root, 1)
    path = sc.sidecar_path(ep, TASK)
    assert main([str(root), "--task", TASK, "-q"]) == 0
    cat = Catalog([root], TASK)
    tab = Session(cat, EpisodePool())
    messages = {}
    for case, change in {
        "deleted": lambda: path.unlink(),
        "damaged": lambda: path.write_text('{"schema": "bpp.keyframes/1", oops'),
    }.items():
        if not path.exists():
            assert main([str(root), "--task", TASK, "-q"]) == 0
        tab.open(cat.entries[0])
        change()
        out = tab.edit("accept")
        assert out.kind == "conflict", out
        messages[case] = out.message
        path.unlink(missing_ok=True)
    record_figure(
        24,
        "conflict messages when the sidecar was deleted / damaged after the tab loaded it",
        "; ".join(f"{k}: {v!r}" for k, v in messages.items()),
        all("revision None" not in m and "revision -1" not in m for m in messages.values()),
    )
    assert "the sidecar was deleted on disk since this tab loaded it" in messages["deleted"]
    assert "not a readable sidecar" in messages["damaged"]
    for m in messages.values():
        assert "revision None" not in m and "revision -1" not in m


# ---------------------------------------------------------------- row 25


def _review(path: Path, at: int) -> sc.Sidecar:
    """A person adds a keyframe at query `at` and accepts (two compare-and-swap saves)."""
    s = sc.load(path)
    s = sc.save(path, edits.add_keyframe(s, s.queries[at].t_ns, lambda t: 7, NOW), 0)
    return sc.save(path, edits.accept(s, NOW), 1)


def test_row25_forced_relabels_never_reuse_a_backup_name(
    tmp_path: Path, capsys, record_figure
) -> None:
    root = tmp_path / "eps"
    (ep,) = make_eps(root, 1)
    path = sc.sidecar_path(ep, TASK)
    reviews = []
    at = (0, 1, 3)  # a human keyframe at another query each time (the vlm one is at 2)
    for i in range(3):  # label, review, --force; delete the sidecar; again
        assert main([str(root), "--task", TASK, "-q"]) == 0
        reviews.append(_review(path, at[i]))
        assert main([str(root), "--task", TASK, "-q", "--force"]) == 0
        path.unlink()
    capsys.readouterr()
    backups = sorted(root.glob(f"{path.name}.*.bak"))
    kept = [b.read_bytes() for b in backups]
    reviewed = [sc.dumps(r).encode() for r in reviews]  # the bytes each review saved
    revisions = sorted({r.review.revision for r in reviews})
    record_figure(
        25,
        "3 times: label, review (revision 2), bpp-label --force, delete the sidecar",
        f"{len(backups)} backups for 3 forced relabels of revision {revisions} "
        f"({', '.join(b.name.removeprefix(path.name) for b in backups)}); "
        f"{sum(r in kept for r in reviewed)}/3 reviews kept byte for byte",
        len(backups) == 3 and all(r in kept for r in reviewed),
    )
    assert revisions == [2]  # the same revision each time: the name alone cannot tell them
    assert len(backups) == 3
    assert all(r in kept for r in reviewed)
    human = {k.t_ns for b in backups for k in sc.load(b).keyframes if k.source == "human"}
    assert human == {r.queries[i].t_ns for r, i in zip(reviews, at, strict=True)}


# ---------------------------------------------------------------- row 26

_OPENS: list[list[str]] = []


def _audit(event: str, args: tuple[object, ...]) -> None:
    if event != "open" or not _OPENS or not isinstance(args[0], str | bytes | os.PathLike):
        return
    path = os.fsdecode(args[0])
    if path.endswith(".keyframes.json"):
        for seen in _OPENS:
            seen.append(path)


sys.addaudithook(_audit)


@contextlib.contextmanager
def _counting_sidecar_reads() -> Iterator[list[str]]:
    seen: list[str] = []
    _OPENS.append(seen)
    try:
        yield seen
    finally:
        _OPENS.remove(seen)


@dataclasses.dataclass
class _Reads:
    connect: int = 0
    open: int = 0  # per episode switch, the most seen
    edit: int = 0  # per edit (every tab's dropdown refreshed), the most seen


def _review_app_reads(root: Path, tabs: int) -> _Reads:
    """Sidecar reads of the real app with `tabs` connected clients: connect, each tab
    switching episode, and an edit in each tab."""
    from tests.support.viewer_clients import ViewerClient, connect_views
    from viewer.app import ReviewApp
    from viewer.security import start_server

    reads = _Reads()
    server, _ = start_server("127.0.0.1", 0)
    catalog = Catalog([root], TASK)
    app = ReviewApp(server, catalog, get_task(TASK))
    clients: list[ViewerClient] = []
    try:
        with _counting_sidecar_reads() as seen:
            clients, views = connect_views(app, server.get_port(), tabs)
        reads.connect = len(seen)
        n = len(catalog.entries)
        for i, view in enumerate(views):
            with _counting_sidecar_reads() as seen:
                view.open(catalog.entries[(i + 1) % n])
            reads.open = max(reads.open, len(seen))
        for view in views:
            with _counting_sidecar_reads() as seen:
                view.hotkey("accept")
            assert "Saved" in view.last_action.content, view.last_action.content
            reads.edit = max(reads.edit, len(seen))
    finally:
        for c in clients:
            c.close()
        app.stop()
        server.stop()
    return reads


@pytest.mark.slow
def test_row26_review_app_reads_do_not_grow_with_episodes_times_tabs(
    tmp_path: Path, record_figure
) -> None:
    from tests.support.review_episodes import write_labeled

    small, big = tmp_path / "one", tmp_path / "ten"
    small.mkdir()
    big.mkdir()
    write_labeled(small, "ep_00.mcap", seconds=2.0)
    for i in range(10):
        write_labeled(big, f"ep_{i:02d}.mcap", seconds=2.0)
    base = _review_app_reads(small, 1)
    many = _review_app_reads(big, 3)
    record_figure(
        26,
        "review app, 10 episodes x 3 tabs vs 1 episode x 1 tab: sidecar files opened",
        f"per edit {many.edit} vs {base.edit}; per episode switch {many.open} vs {base.open}; "
        f"connecting all tabs {many.connect} vs {base.connect} (10 x 3 = 30 would be a "
        "full rescan per tab)",
        many.edit == base.edit and many.open == base.open and many.connect <= 10 + 3,
    )
    assert many.edit == base.edit <= 3  # the save's check, the edited file's status
    assert many.open == base.open <= 1  # the sidecar of the episode switched to
    assert many.connect <= 10 + 3  # each sidecar once, plus each tab's first episode
