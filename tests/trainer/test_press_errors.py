"""benchmarks/press_errors.py: wrong presses classified against the caps' layout."""

from __future__ import annotations

import numpy as np

from tests.support.benchmarks import load_benchmark

#: A 3x3 keypad at a 0.1 m pitch, digits 1-9 row by row.
LABELS = [str(d) for d in range(1, 10)]
POSITIONS = np.array([(0.1 * (i % 3), 0.1 * (i // 3)) for i in range(9)])


def test_wrong_presses_name_the_digit_wanted_and_how_far_its_cap_is() -> None:
    pe = load_benchmark("press_errors")
    errors = pe.wrong_presses("1266", "1234", LABELS, POSITIONS)
    assert [(e.index, e.wanted, e.pressed) for e in errors] == [(2, "3", "6"), (3, "4", "6")]
    assert np.isclose(errors[0].spacings, 1.0)  # 3 and 6 are neighbours in a column
    assert np.isclose(errors[1].spacings, 2.0)  # 4 and 6 are two apart in a row
    assert errors[0].first and not errors[1].first
    assert not errors[0].repeat and errors[1].repeat  # the second 6 pressed where it was
    # A corner cap (3) has 2 of 8 other caps adjacent; a middle one of an edge (4), 3 of 8.
    assert np.isclose(errors[0].adjacent_share, 2 / 8)
    assert np.isclose(errors[1].adjacent_share, 3 / 8)


def test_a_wrong_press_on_the_cap_pressed_before_a_right_one_is_a_repeat() -> None:
    pe = load_benchmark("press_errors")
    (e,) = pe.wrong_presses("11", "12", LABELS, POSITIONS)
    assert e.repeat and e.first and np.isclose(e.spacings, 1.0)


def test_presses_missing_at_the_end_are_counted_apart_from_wrong_ones() -> None:
    pe = load_benchmark("press_errors")
    assert pe.wrong_presses("12", "1234", LABELS, POSITIONS) == []
    assert pe.missing_presses("12", "1234") == 2
    assert pe.missing_presses("", "1234") == 4
    assert pe.missing_presses("1234", "1234") == 0


def test_the_summary_splits_adjacent_caps_from_farther_ones() -> None:
    pe = load_benchmark("press_errors")
    assert np.isclose(pe.cap_spacing(POSITIONS), 0.1)
    errors = pe.wrong_presses("2", "1", LABELS, POSITIONS)  # adjacent
    errors += pe.wrong_presses("15", "19", LABELS, POSITIONS)  # diagonal: 1.41 spacings
    s = pe.summarize(errors, [0, 0, 3])
    assert s["wrong presses"] == 2 and s["on the adjacent cap"] == 1
    assert s["on the cap pressed just before"] == 0
    assert s["on a diagonal or farther cap"] == 1 and s["first errors"] == 2
    assert s["first errors, adjacent cap"] == 1
    assert np.isclose(s["  expected at random"], round(2 / 8 + 2 / 8, 1))  # two corners
    assert s["presses missing at the end"] == 3 and s["episodes with presses missing"] == 1


def test_the_summary_counts_presses_made_again_where_the_hand_was() -> None:
    pe = load_benchmark("press_errors")
    errors = pe.wrong_presses("1116666", "1112134", LABELS, POSITIONS)
    s = pe.summarize(errors, [0])
    # 6 for 2 (not a repeat: 1 came before), then three 6s pressed where the hand was.
    assert s["wrong presses"] == 4 and s["on the cap pressed just before"] == 3
    assert s["first errors"] == 1


def test_episodes_are_counted_by_how_far_into_the_password_they_were_right() -> None:
    pe = load_benchmark("press_errors")
    assert pe.right_prefix("1116666", "1112134") == 3
    assert pe.right_prefix("1112134", "1112134") == 7
    assert pe.right_prefix("", "1112134") == 0 and pe.right_prefix("2", "1112134") == 0
    assert pe.right_prefix("11", "1112134") == 2  # ended short: right as far as it went
    # A later right press after a wrong one does not count: 1 right, then 5 for 1.
    assert pe.right_prefix("1512134", "1112134") == 1
    counts = pe.prefix_counts([3, 3, 7, 0], 7)
    assert counts["right through press 1"] == 3 and counts["right through press 3"] == 3
    assert counts["right through press 4"] == 1 and counts["right through press 7"] == 1
    assert len(counts) == 7
