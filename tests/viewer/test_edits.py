"""Pure keyframe edits: each returns a valid new sidecar with a history entry."""

from __future__ import annotations

import dataclasses
from datetime import UTC, datetime

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas.sidecar import dumps, loads
from tests.support.review_episodes import SEC, make_sidecar
from viewer import edits

NOW = datetime(2026, 12, 13, 1, 30, 0, 123456, tzinfo=UTC)
START, END = SEC, 6 * SEC


def step_at(t_ns: int) -> int:
    return (t_ns - START) * 50 // SEC


def sidecar(answers: str = "nnyynn"):
    return make_sidecar(START, END, answers)


def test_add_keyframe_inserts_sorted_human_keyframe_and_history():
    sc = sidecar()
    assert [k.t_ns for k in sc.keyframes] == [START + 2 * SEC]
    new = edits.add_keyframe(sc, START + SEC // 2, step_at, NOW)
    assert [k.t_ns for k in new.keyframes] == [START + SEC // 2, START + 2 * SEC]
    assert new.keyframes[0].source == "human"
    assert new.keyframes[0].step == 25
    assert new.review.status == "edited"
    (entry,) = new.review.history
    assert (entry.op, entry.step, entry.t_ns, entry.revision) == ("add", 25, START + SEC // 2, 1)
    assert entry.time == "2026-12-13T01:30:00.123Z"
    assert sc.keyframes != new.keyframes  # the input is untouched
    assert loads(dumps(new)) == new  # still a valid sidecar


def test_add_keyframe_clamps_into_episode_and_refuses_duplicates():
    sc = sidecar()
    new = edits.add_keyframe(sc, END + 10 * SEC, step_at, NOW)
    assert new.keyframes[-1].t_ns == END
    with pytest.raises(edits.EditError, match="already exists"):
        edits.add_keyframe(new, END, step_at, NOW)


def test_delete_removes_the_keyframe_nearest_the_time():
    sc = edits.add_keyframe(sidecar(), START + 5 * SEC, step_at, NOW)
    new = edits.delete_keyframe(sc, START + 4 * SEC, NOW)
    assert [k.t_ns for k in new.keyframes] == [START + 2 * SEC]
    assert new.review.history[-1].op == "delete"
    assert new.review.history[-1].t_ns == START + 5 * SEC
    with pytest.raises(edits.EditError, match="no keyframe"):
        edits.delete_keyframe(edits.delete_keyframe(new, 0, NOW), 0, NOW)


def test_nudge_moves_to_the_adjacent_query_and_marks_it_human():
    sc = sidecar()
    later = edits.nudge_keyframe(sc, START + 2 * SEC, 1, step_at, NOW)
    assert [(k.t_ns, k.source) for k in later.keyframes] == [(START + 3 * SEC, "human")]
    earlier = edits.nudge_keyframe(later, START, -1, step_at, NOW)
    assert earlier.keyframes[0].t_ns == START + 2 * SEC
    assert [e.op for e in earlier.review.history] == ["nudge", "nudge"]


def test_nudge_never_passes_a_neighbour_or_the_episode_end():
    sc = edits.add_keyframe(sidecar(), START + 3 * SEC, step_at, NOW)
    with pytest.raises(edits.EditError, match="neighbour"):
        edits.nudge_keyframe(sc, START + 2 * SEC, 1, step_at, NOW)
    at_end = edits.add_keyframe(sidecar(), END, step_at, NOW)
    with pytest.raises(edits.EditError, match="end"):
        edits.nudge_keyframe(at_end, END, 1, step_at, NOW)


def test_nudge_without_queries_moves_one_query_period():
    sc = make_sidecar(START, END, "")
    sc = edits.add_keyframe(sc, START + 2 * SEC, step_at, NOW)
    new = edits.nudge_keyframe(sc, START, 1, step_at, NOW)
    assert new.keyframes[0].t_ns == START + 3 * SEC


def test_accept_keeps_keyframes_and_sets_status():
    sc = sidecar()
    new = edits.accept(sc, NOW)
    assert new.keyframes == sc.keyframes
    assert new.review.status == "accepted"
    assert new.review.history[-1].op == "accept"
    edited = edits.add_keyframe(new, START, step_at, NOW)
    assert edited.review.status == "edited"


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(st.sampled_from(["add", "delete", "back", "fwd"]), st.integers(0, 7 * SEC)),
        max_size=25,
    )
)
def test_any_edit_sequence_leaves_a_valid_sidecar(ops):
    sc = sidecar("nnyynnyy")
    for op, t in ops:
        try:
            if op == "add":
                sc = edits.add_keyframe(sc, t, step_at, NOW)
            elif op == "delete":
                sc = edits.delete_keyframe(sc, t, NOW)
            else:
                sc = edits.nudge_keyframe(sc, t, -1 if op == "back" else 1, step_at, NOW)
        except edits.EditError:
            continue
        times = [k.t_ns for k in sc.keyframes]
        assert times == sorted(set(times))
        assert all(START <= x <= END for x in times)
    assert loads(dumps(sc)) == sc


def test_undo_puts_back_keyframes_and_status_as_a_new_history_entry():
    sc = sidecar()
    added = edits.add_keyframe(sc, START + SEC // 2, step_at, NOW)
    back = edits.undo(added, edits.Before.of(sc, added), NOW)
    assert back.keyframes == sc.keyframes
    assert back.review.status == "unreviewed"
    assert [e.op for e in back.review.history] == ["add", "undo"]
    undo_entry = back.review.history[-1]
    assert (undo_entry.step, undo_entry.t_ns) == (25, START + SEC // 2)  # names what it undid
    assert undo_entry.revision == added.review.revision + 1
    assert loads(dumps(back)) == back


@settings(max_examples=60, deadline=None)
@given(
    st.lists(
        st.tuples(
            st.sampled_from(["add", "delete", "back", "fwd", "accept"]), st.integers(0, 7 * SEC)
        ),
        max_size=15,
    )
)
def test_undoing_every_edit_in_turn_walks_back_through_each_state(ops):
    sc = sidecar("nnyynnyy")
    states = [sc]
    undo: list[edits.Before] = []
    for op, t in ops:
        try:
            if op == "add":
                new = edits.add_keyframe(sc, t, step_at, NOW)
            elif op == "delete":
                new = edits.delete_keyframe(sc, t, NOW)
            elif op == "accept":
                new = edits.accept(sc, NOW)
            else:
                new = edits.nudge_keyframe(sc, t, -1 if op == "back" else 1, step_at, NOW)
        except edits.EditError:
            continue
        undo.append(edits.Before.of(sc, new))
        sc = dataclasses.replace(new, review=dataclasses.replace(new.review, revision=len(undo)))
        states.append(sc)
    n_edits = len(undo)
    while undo:
        sc = edits.undo(sc, undo.pop(), NOW)
        states.pop()
        assert (sc.keyframes, sc.review.status) == (states[-1].keyframes, states[-1].review.status)
    assert len(sc.review.history) == 2 * n_edits  # every edit and every undo is recorded
