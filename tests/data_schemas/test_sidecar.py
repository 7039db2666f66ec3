"""Sidecar schema, validation, atomic compare-and-swap saves."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

from data_schemas import sidecar as sc
from data_schemas.errors import SidecarConflict, SidecarError
from tests.support.sidecars import make_sidecar


def test_round_trip_is_exact_and_has_the_design_fields() -> None:
    s = make_sidecar()
    text = sc.dumps(s)
    obj = json.loads(text)
    assert obj["schema"] == "bpp.keyframes/1"
    assert set(obj) == {
        "schema",
        "episode",
        "task",
        "detector",
        "queries",
        "keyframes",
        "complete",
        "review",
    }
    assert set(obj["episode"]) >= {"path", "sha256", "start_ns", "end_ns"}
    assert set(obj["queries"][0]) >= {"t_ns", "answer", "raw", "latency_ms"}
    assert set(obj["keyframes"][0]) == {"t_ns", "step", "source"}
    assert obj["review"] == {"status": "unreviewed", "revision": 0, "history": []}
    assert sc.loads(text) == s
    assert sc.dumps(sc.loads(text)) == text
    assert "server" not in obj["detector"]  # the provider's own endpoint: not written


def test_the_labeling_server_is_written_only_when_set_and_read_back() -> None:
    s = make_sidecar()
    at = dataclasses.replace(
        s, detector=dataclasses.replace(s.detector, server="http://127.0.0.1:8000")
    )
    text = sc.dumps(at)
    assert json.loads(text)["detector"]["server"] == "http://127.0.0.1:8000"
    assert sc.loads(text) == at and sc.loads(sc.dumps(s)).detector.server is None
    bad = json.loads(text)
    bad["detector"]["server"] = 8000
    with pytest.raises(SidecarError, match=r"detector\.server"):
        sc.loads(json.dumps(bad))


@pytest.mark.parametrize(
    ("mutate", "fragment"),
    [
        (lambda o: o.update(schema="bpp.keyframes/2"), "schema"),
        (lambda o: o["keyframes"].append(dict(o["keyframes"][0])), "strictly increasing"),
        (lambda o: o["keyframes"][0].update(t_ns=-1), "out of range"),
        (lambda o: o["keyframes"][0].update(t_ns=10**12), "outside the episode"),
        (lambda o: o["keyframes"][0].update(step="3"), "integer"),
        (lambda o: o["keyframes"][0].update(source="robot"), "source"),
        (lambda o: o["queries"][0].update(answer="maybe"), "answer"),
        (lambda o: o["queries"][0].update(latency_ms=-3), "negative"),
        (lambda o: o["review"].update(status="done"), "status"),
        (lambda o: o.update(complete="yes"), "complete"),
        (lambda o: o.pop("episode"), "episode"),
        (lambda o: o["detector"].update(rate_hz=0), "rate_hz"),
        (lambda o: o["detector"].update(cameras="/cam"), "cameras"),
    ],
)
def test_invalid_sidecars_are_rejected_with_the_field(mutate, fragment) -> None:
    obj = json.loads(sc.dumps(make_sidecar()))
    mutate(obj)
    with pytest.raises(SidecarError) as e:
        sc.loads(json.dumps(obj), "x.json")
    assert fragment in str(e.value) and str(e.value).startswith("x.json:")


def test_nan_and_non_json_are_rejected() -> None:
    text = sc.dumps(make_sidecar()).replace('"latency_ms": 12.5', '"latency_ms": NaN', 1)
    with pytest.raises(SidecarError, match="JSON"):
        sc.loads(text)
    with pytest.raises(SidecarError, match="JSON"):
        sc.loads(b"\xff\xfe{")
    with pytest.raises(SidecarError):
        sc.loads("[1, 2]")


def test_huge_keyframe_lists_are_rejected() -> None:
    obj = json.loads(sc.dumps(make_sidecar()))
    obj["keyframes"] = [
        {"t_ns": i, "step": 0, "source": "vlm"} for i in range(sc.MAX_KEYFRAMES + 1)
    ]
    obj["episode"]["end_ns"] = 10**12
    with pytest.raises(SidecarError, match="limit"):
        sc.loads(json.dumps(obj))


def test_save_is_compare_and_swap(tmp_path: Path) -> None:
    p = tmp_path / "ep.mcap.drawer_search.keyframes.json"
    first = sc.save(p, make_sidecar(), None)
    assert first.review.revision == 0
    with pytest.raises(SidecarConflict) as e:
        sc.save(p, make_sidecar(), None)  # expected no file, there is one
    assert e.value.current_revision == 0
    second = sc.save(p, make_sidecar(keyframes=(1,)), sc.load(p))
    assert second.review.revision == 1
    with pytest.raises(SidecarConflict):
        sc.save(p, make_sidecar(keyframes=(3,)), first)  # stale writer
    with pytest.raises(SidecarConflict):
        sc.save(p, make_sidecar(keyframes=(3,)), 0)  # stale by revision alone, too
    assert sc.load(p).keyframes == second.keyframes  # nothing overwritten
    assert [f.name for f in tmp_path.iterdir() if f.suffix == ".tmp"] == []


def test_overwrite_bumps_past_the_current_revision(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    sc.save(p, make_sidecar(), None)
    sc.save(p, make_sidecar(), sc.load(p))
    assert sc.overwrite(p, make_sidecar()).review.revision == 2
    p.write_text("garbage")
    assert sc.overwrite(p, make_sidecar()).review.revision == 0


def test_a_sidecar_deleted_and_labeled_again_is_not_the_one_loaded(tmp_path: Path) -> None:
    p = tmp_path / "ep.mcap.drawer_search.keyframes.json"
    loaded = sc.save(p, make_sidecar(), None)  # what a viewer tab loaded: revision 0
    p.unlink()
    relabeled = sc.save(p, make_sidecar(n_queries=9), None)  # a new file, revision 0 again
    assert relabeled.review.revision == loaded.review.revision == 0
    assert relabeled.generation != loaded.generation
    edit = dataclasses.replace(loaded, review=dataclasses.replace(loaded.review, status="accepted"))
    with pytest.raises(SidecarConflict, match="relabeled since it was loaded") as e:
        sc.save(p, edit, loaded)  # by what was loaded
    assert e.value.current_revision == 0
    with pytest.raises(SidecarConflict, match="relabeled"):
        sc.save(p, edit, loaded.review.revision)  # by revision: the generation still differs
    assert sc.load(p) == relabeled


def test_a_hand_edit_that_keeps_the_revision_is_not_overwritten(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    loaded = sc.save(p, make_sidecar(), None)
    p.write_text(p.read_text().replace('"raw": "NO"', '"raw": "no"', 1))
    with pytest.raises(SidecarConflict, match="same revision, other content"):
        sc.save(p, loaded, loaded)
    assert '"raw": "no"' in p.read_text()


def test_conflicts_say_what_happened_in_words(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    loaded = sc.save(p, make_sidecar(), None)
    p.unlink()
    with pytest.raises(SidecarConflict, match="deleted on disk") as e:
        sc.save(p, loaded, loaded)
    assert e.value.current_revision is None
    p.write_text("garbage")
    with pytest.raises(SidecarConflict, match="not a readable sidecar") as e:
        sc.save(p, loaded, loaded)
    assert e.value.current_revision == -1
    p.unlink()
    first = sc.save(p, make_sidecar(), None)
    sc.save(p, make_sidecar(), first)
    with pytest.raises(SidecarConflict, match=r"saved again since it was loaded \(revision 1 now"):
        sc.save(p, first, first)


def test_old_sidecars_without_a_generation_load_and_get_one_when_saved(tmp_path: Path) -> None:
    p = tmp_path / "s.json"
    old_text = sc.dumps(make_sidecar())  # no generation: what earlier versions wrote
    assert "generation" not in json.loads(old_text)
    p.write_text(old_text)
    old = sc.load(p)
    assert old.generation == ""
    saved = sc.save(p, old, old)
    assert saved.generation and json.loads(p.read_text())["generation"] == saved.generation
    assert sc.save(p, saved, saved).generation == saved.generation  # kept by later saves
    with pytest.raises(SidecarError, match="generation"):
        sc.loads(
            old_text.replace(
                '"schema": "bpp.keyframes/1"', '"schema": "bpp.keyframes/1", "generation": 7'
            )
        )


def _reviewed(p: Path) -> sc.Sidecar:
    s = sc.load(p)
    edited = dataclasses.replace(s, review=dataclasses.replace(s.review, status="accepted"))
    return sc.save(p, edited, s)


def test_backups_of_forced_relabels_never_reuse_a_name(tmp_path: Path) -> None:
    p = tmp_path / "ep.mcap.drawer_search.keyframes.json"
    kept = []
    for _ in range(3):  # label, review, force; delete; ... : revision 1 each time
        sc.save(p, make_sidecar(), None)
        kept.append(sc.dumps(_reviewed(p)))
        ow = sc.overwrite_with(p, lambda cur: make_sidecar())
        assert ow.backup is not None and ow.replaced_review
        p.unlink()
    backups = sorted(tmp_path.glob(f"{p.name}.*.bak"))
    assert [b.name for b in backups] == [
        f"{p.name}.rev1.bak",
        f"{p.name}.rev1.copy2.bak",
        f"{p.name}.rev1.copy3.bak",
    ]
    assert sorted(b.read_text() for b in backups) == sorted(kept)
    assert [f.name for f in tmp_path.iterdir() if f.suffix == ".tmp"] == []


def test_json_object_is_the_records_fields_in_order() -> None:
    s = make_sidecar()
    edit = sc.Edit("add", 3, 10**9, "2026-01-01T00:00:00.000Z", 1)
    s = dataclasses.replace(s, review=sc.Review("edited", 1, (edit,)), generation="ab" * 16)
    obj = sc.sidecar_to_obj(s)
    full = dataclasses.asdict(s)
    assert obj["queries"] == list(full["queries"])
    assert obj["keyframes"] == list(full["keyframes"])
    assert obj["review"] == {**full["review"], "history": list(full["review"]["history"])}
    assert obj["episode"] == full["episode"] and obj["task"] == full["task"]
    assert list(obj) == [
        "schema",
        "generation",
        "episode",
        "task",
        "detector",
        "queries",
        "keyframes",
        "complete",
        "review",
    ]
    assert "content_sha256" not in sc.dumps(s)


def test_sidecar_path_next_to_episode_and_under_out(tmp_path: Path) -> None:
    ep = tmp_path / "data" / "day1" / "ep_7"
    assert sc.sidecar_path(ep, "t") == tmp_path / "data" / "day1" / "ep_7.t.keyframes.json"
    out = sc.sidecar_path(ep, "t", tmp_path / "out", tmp_path / "data")
    # Mirrored relative to the parent of the root (docs/design.md, Sidecars).
    assert out == tmp_path / "out" / "data" / "day1" / "ep_7.t.keyframes.json"


@given(
    st.lists(st.integers(0, 10**6), unique=True, max_size=30),
    st.sampled_from(sc.STATUSES),
    st.integers(0, 10**6),
)
def test_load_dump_round_trip_property(times, status, revision) -> None:
    times = sorted(times)
    base = make_sidecar()
    s = dataclasses.replace(
        base,
        episode=dataclasses.replace(base.episode, end_ns=10**6),
        queries=tuple(sc.Query(t, "no", "NO", 1.0) for t in times),
        keyframes=tuple(sc.Keyframe(t, i, "human") for i, t in enumerate(times)),
        review=sc.Review(status, revision, (sc.Edit("add", 1, 2, "2026-01-01T00:00:00Z", 1),)),
    )
    assert sc.loads(sc.dumps(s)) == s


@given(
    st.recursive(
        st.none()
        | st.booleans()
        | st.integers()
        | st.floats(allow_nan=False)
        | st.text(max_size=5),
        lambda kids: (
            st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4)
        ),
        max_leaves=20,
    )
)
def test_arbitrary_json_only_raises_sidecar_error(obj) -> None:
    with contextlib.suppress(SidecarError):
        sc.sidecar_from_obj(obj)


def test_finite_check_covers_infinity() -> None:
    obj = json.loads(sc.dumps(make_sidecar()))
    obj["queries"][0]["latency_ms"] = math.inf
    with pytest.raises(SidecarError):
        sc.sidecar_from_obj(obj)
