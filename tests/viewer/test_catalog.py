"""Episode discovery, review status, "next unreviewed" and the folder boundary."""

from __future__ import annotations

import dataclasses
import os
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas.sidecar import load, save, sidecar_path
from tests.support.review_episodes import TASK, make_sidecar, write_episode, write_labeled
from viewer.catalog import Catalog, CatalogError, EntryState
from viewer.edits import accept
from viewer.frames import EpisodePool
from viewer.session import Session

_WATCH: list[tuple[Path, list[str]]] = []


def _audit(event: str, args: tuple[object, ...]) -> None:
    if event == "open" and _WATCH and isinstance(args[0], str | bytes | os.PathLike):
        path = os.fsdecode(args[0])  # type: ignore[arg-type]
        for forbidden, seen in _WATCH:
            if os.path.realpath(path).startswith(str(forbidden)):
                seen.append(path)


sys.addaudithook(_audit)


@pytest.fixture
def opened_outside(tmp_path: Path) -> Iterator[tuple[Path, list[str]]]:
    """(a folder outside the root, the list of opens under it seen while the test runs)."""
    outside = tmp_path / "outside"
    outside.mkdir()
    watch = (outside.resolve(), [])
    _WATCH.append(watch)
    yield watch
    _WATCH.remove(watch)


def test_lists_every_episode_with_status_and_keyframe_count(episodes: Path):
    cat = Catalog([episodes], TASK)
    assert [e.key for e in cat.entries] == ["ep_a.mcap", "ep_b.mcap", "ep_c.mcap"]
    labels = [cat.label(e) for e in cat.entries]
    assert labels == [
        "ep_a.mcap · unreviewed · 1 kf",
        "ep_b.mcap · unreviewed · 2 kf",
        "ep_c.mcap · unlabeled",
    ]


def test_next_unreviewed_skips_reviewed_and_unlabeled_and_wraps(episodes: Path):
    cat = Catalog([episodes], TASK)
    a, b, _c = cat.entries
    assert cat.next_unreviewed(None) == a
    assert cat.next_unreviewed(a) == b
    assert cat.next_unreviewed(b) == a  # c is unlabeled: wraps to a
    sc = load(b.sidecar)
    save(b.sidecar, accept(sc, datetime.now(UTC)), sc.review.revision)
    assert cat.state(b).status == "accepted"
    assert cat.next_unreviewed(a) is None


def test_listed_status_follows_the_file_not_what_a_session_saved(episodes: Path):
    cat = Catalog([episodes], TASK)
    a = cat.entries[0]
    sc = load(a.sidecar)
    saved = save(a.sidecar, accept(sc, datetime.now(UTC)), sc)
    cat.note_saved(a, saved)
    assert cat.state(a).status == "accepted"
    # another writer replaces it with other bytes: the listing shows those
    theirs = save(a.sidecar, dataclasses.replace(saved, keyframes=()), saved)
    assert cat.state(a) == EntryState("accepted", 0, theirs.review.revision, True)
    a.sidecar.unlink()
    assert cat.state(a).status == "unlabeled"


def test_invalid_sidecar_is_listed_as_invalid(episodes: Path):
    (episodes / f"ep_a.mcap.{TASK}.keyframes.json").write_text("{not json")
    cat = Catalog([episodes], TASK)
    st = cat.state(cat.entries[0])
    assert st.status == "invalid"
    assert "not valid JSON" in st.error


def test_sidecars_under_out_dir(tmp_path: Path):
    root, out = tmp_path / "eps", tmp_path / "labels"
    (root / "sub").mkdir(parents=True)
    ep = write_episode(root / "sub" / "ep.mcap", 2.0)
    sc_path = sidecar_path(ep, TASK, out, root)
    assert sc_path == out / "eps" / "sub" / f"ep.mcap.{TASK}.keyframes.json"  # under OUT/<root>/
    save(sc_path, make_sidecar(10**9, 3 * 10**9, "nyn"), None)
    cat = Catalog([root], TASK, out)
    assert cat.entries[0].key == "sub/ep.mcap"
    assert cat.label(cat.entries[0]) == "sub/ep.mcap · unreviewed · 1 kf"


def test_no_episodes_is_a_one_line_error(tmp_path: Path):
    with pytest.raises(CatalogError, match="no episodes found"):
        Catalog([tmp_path], TASK)


HOSTILE_KEYS = [
    "../outside/evil.mcap",
    "/etc/passwd",
    "..%2Foutside%2Fevil.mcap",
    "ep_a.mcap\x00.txt",
    "ep_a.mcap/../../outside/evil.mcap",
    "A" * 4096,
    "A" * 5000,
    "%2e%2e/%2e%2e/etc/passwd",
    "\\..\\outside\\evil.mcap",
    "file:///etc/passwd",
    "ep_a.mcap ",
    " ep_a.mcap",
    "./ep_a.mcap",
    "eps/ep_a.mcap",
    "~/ep_a.mcap",
    "ep_a.mcap · unreviewed · 1 kf",
    "",
    ".",
    "..",
    "ep_a.MCAP",
    "ep_a.mcap\n",
    "\u202eep_a.mcap",
    "ep_a.mcap%00",
    "//outside/evil.mcap",
    "outside/evil.mcap",
    "evil.mcap",
    "link_out.mcap",
    "sub/../ep_a.mcap",
]
# Encoded and doubled forms of "../" in front of a real name and an outside one.
HOSTILE_KEYS += [
    pre + name
    for pre in (
        "%2e%2e%2f",
        "%252e%252e%252f",
        "..%c0%af",
        "....//",
        "..;/",
        "\\..\\",
        "/proc/self/root/",
        "dir_out/",
        "\x00../",
        "%00../",
        "..\\",
        "../../",
    )
    for name in ("ep_a.mcap", "evil.mcap")
]
assert len(HOSTILE_KEYS) >= 50


def test_hostile_keys_and_symlinks_out_of_root_are_never_opened(
    tmp_path: Path, opened_outside: tuple[Path, list[str]]
):
    outside, seen = opened_outside
    root = tmp_path / "eps"
    root.mkdir()
    write_labeled(root, "ep_a.mcap")
    evil, evil_sc = write_labeled(outside, "evil.mcap")
    os.symlink(evil, root / "link_out.mcap")  # an episode symlinked out of the root
    os.symlink(outside, root / "dir_out")  # a folder symlinked out of the root
    seen.clear()
    cat = Catalog([root], TASK)
    assert [e.key for e in cat.entries] == ["ep_a.mcap"]
    assert any("link_out.mcap" in s for s in cat.skipped)
    for key in [*HOSTILE_KEYS, None, 7, b"ep_a.mcap", ["ep_a.mcap"]]:
        assert cat.lookup(key) is None
    session = Session(cat, EpisodePool())
    session.open(cat.entries[0])
    assert session.edit("add").kind == "saved"
    assert seen == []
    assert load(evil_sc).review.revision == 0
    assert seen, "the open() watcher must see a file opened outside the root"


def test_sidecar_symlinked_out_of_root_is_not_read_or_followed(
    tmp_path: Path, opened_outside: tuple[Path, list[str]]
):
    outside, seen = opened_outside
    root = tmp_path / "eps"
    root.mkdir()
    write_labeled(root, "ok.mcap", seconds=2.0)
    write_episode(root / "ep.mcap", 2.0)
    _, evil_sc = write_labeled(outside, "ep.mcap", seconds=2.0)
    os.symlink(evil_sc, root / f"ep.mcap.{TASK}.keyframes.json")
    seen.clear()
    cat = Catalog([root], TASK)
    assert [e.key for e in cat.entries] == ["ok.mcap"]
    assert any("sidecar resolves outside" in s for s in cat.skipped)
    assert seen == []


def test_bag_folder_with_a_file_symlinked_out_of_root_is_skipped(
    make_episode, tmp_path: Path, opened_outside: tuple[Path, list[str]]
):
    outside, seen = opened_outside
    root = tmp_path / "eps"
    root.mkdir()
    write_labeled(root, "ok.mcap", seconds=2.0)
    real_bag = make_episode("bag", "bag2_sqlite", folder=outside, duration_s=1.0)
    bag = root / "bag"
    bag.mkdir()
    for f in real_bag.iterdir():
        if f.name == "metadata.yaml":
            (bag / f.name).write_bytes(f.read_bytes())
        else:
            os.symlink(f, bag / f.name)
    seen.clear()
    cat = Catalog([root], TASK)
    assert [e.key for e in cat.entries] == ["ok.mcap"]
    assert any("resolves outside" in s for s in cat.skipped)
    assert seen == []


@settings(max_examples=200, deadline=None)
@given(st.one_of(st.text(max_size=300), st.binary(max_size=50), st.integers(), st.none()))
def test_lookup_accepts_only_exact_keys(tmp_path_factory, key):
    cat = _small_catalog(tmp_path_factory)
    got = cat.lookup(key)
    assert got is None if key != "ep_a.mcap" else got is cat.entries[0]


_CATALOGS: dict[str, Catalog] = {}


def _small_catalog(factory: pytest.TempPathFactory) -> Catalog:
    if "c" not in _CATALOGS:
        root = factory.mktemp("lookup")
        write_labeled(root, "ep_a.mcap", seconds=1.0, answers="ny")
        _CATALOGS["c"] = Catalog([root], TASK)
    return _CATALOGS["c"]
