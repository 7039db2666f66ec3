"""sim/timing.py: press intervals, window coverage and the elapsed-time (clock) predictor."""

from __future__ import annotations

import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from sim.timing import (
    clock_predict,
    clock_score,
    phase_coverage,
    press_counts,
    press_intervals,
    sampled_onsets,
    window_coverage,
)

signals = st.lists(st.booleans(), min_size=1, max_size=200)


@given(signals)
def test_press_intervals_rebuild_the_signal(down: list[bool]) -> None:
    rebuilt = np.zeros(len(down), bool)
    for on, off in press_intervals(down):
        assert 0 <= on < off <= len(down)
        rebuilt[on:off] = True
    assert rebuilt.tolist() == down
    assert int(press_counts(down)[-1]) == len(press_intervals(down))


@given(signals, st.integers(1, 60))
def test_a_press_at_least_one_stride_long_is_seen_at_every_phase(
    down: list[bool], stride: int
) -> None:
    steps = np.arange(len(down))
    for on, off in press_intervals(down):
        seen = [
            bool(np.any((steps[p::stride] >= on) & (steps[p::stride] < off))) for p in range(stride)
        ]
        assert sum(seen) / stride == phase_coverage(on, off, stride)
        assert all(seen) == (off - on >= stride)


def test_window_coverage_counts_presses_seen_at_every_phase() -> None:
    assert window_coverage([(0, 50), (100, 149), (200, 260)], 50) == 2 / 3
    assert window_coverage([], 50) == 1.0


def test_sampled_onsets_merge_presses_closer_than_the_stride() -> None:
    down = [False] * 10 + [True] * 30 + [False] * 5 + [True] * 30 + [False] * 30
    assert sampled_onsets(down, 1, 0) == 2
    assert {sampled_onsets(down, 25, p) for p in range(25)} == {1, 2}  # a 5-step gap: sometimes
    assert sampled_onsets([True, True], 1, 0) == 1  # down at the start is an onset


def test_clock_predict_is_the_majority_at_that_time_and_ended_curves_keep_their_count() -> None:
    curves = [np.array([0, 1, 1, 2]), np.array([0, 0, 1, 2]), np.array([0, 1])]
    assert clock_predict(curves, 1) == 1
    assert clock_predict(curves, 3) == 2
    assert clock_predict([np.array([0, 1]), np.array([0, 2])], 1) == 1  # tie: the smaller


def _demo(lag: int) -> np.ndarray:
    """Two 10-step presses, the first at `lag`, the second 20 steps after it."""
    d = np.zeros(lag + 60, bool)
    d[lag : lag + 10] = True
    d[lag + 30 : lag + 40] = True
    return d


def test_clock_score_is_perfect_for_one_pace_and_drops_for_mixed_paces() -> None:
    same = clock_score({"p": [press_counts(_demo(5))] * 3}, [("p", _demo(5))], grid=5)
    assert same.decision_rate == 1.0 and same.all_right_rate == 1.0 and same.sample_rate == 1.0
    train = {"p": [press_counts(_demo(5)), press_counts(_demo(25)), press_counts(_demo(25))]}
    mixed = clock_score(train, [("p", _demo(5)), ("q", _demo(5))], grid=5)
    assert mixed.skipped == 1 and mixed.episodes == 1 and mixed.decisions == 2
    assert mixed.all_right_rate == 0.0 and mixed.sample_rate < 1.0
