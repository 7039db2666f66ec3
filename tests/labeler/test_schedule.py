"""Query times and rising edges (property tests)."""

from __future__ import annotations

import itertools

from hypothesis import given
from hypothesis import strategies as st

from labeler.schedule import effective_answers, query_times, rising_edges

answers = st.lists(st.sampled_from(["yes", "no", "unknown"]), max_size=200)


def test_query_times_follow_the_design_formula() -> None:
    assert query_times(0, 3 * 10**9, 1.0) == [0, 10**9, 2 * 10**9, 3 * 10**9]
    assert query_times(5, 5 + 10**9 - 1, 1.0) == [5]
    assert query_times(0, 10**9, 2.0) == [0, 5 * 10**8, 10**9]
    assert query_times(10, 5, 1.0) == []


@given(st.integers(0, 10**12), st.integers(0, 10**11), st.floats(0.1, 30.0))
def test_query_times_property(start, length, rate) -> None:
    ts = query_times(start, start + length, rate)
    assert ts[0] == start
    assert all(b > a for a, b in itertools.pairwise(ts))
    assert ts[-1] <= start + length
    # no drift: the k-th time is exactly start + round(k / rate)
    k = len(ts) - 1
    assert ts[-1] == start + round(k * 1e9 / rate)
    assert start + round((k + 1) * 1e9 / rate) > start + length


def test_rising_edges_examples() -> None:
    assert rising_edges(["no", "yes", "yes", "no", "yes"]) == [1, 4]
    assert rising_edges(["yes", "yes"]) == [0]  # before the first query counts as NO
    assert rising_edges(["no", "unknown", "yes"]) == [2]
    assert rising_edges(["no", "yes", "unknown", "yes"]) == [1]  # unknown holds YES
    assert rising_edges(["yes", "unknown", "no", "unknown", "yes"]) == [0, 4]
    assert rising_edges(["unknown", "unknown"]) == []
    assert rising_edges(["yes", "no"] * 5, cap=3) == [0, 2, 4]


@given(answers, st.none() | st.integers(1, 5))
def test_edges_are_increasing_yes_and_separated_by_no(ans, cap) -> None:
    edges = rising_edges(ans, cap)
    assert all(b > a for a, b in itertools.pairwise(edges))
    assert all(ans[k] == "yes" for k in edges)
    for a, b in itertools.pairwise(edges):
        assert "no" in ans[a + 1 : b]
    if cap is not None:
        assert len(edges) <= cap
        assert edges == rising_edges(ans)[:cap]


@given(answers, st.integers(0, 199))
def test_unknown_never_creates_or_hides_an_edge(ans, i) -> None:
    if i >= len(ans) or ans[i] != "unknown":
        return
    eff = effective_answers(ans)
    held = eff[i - 1] if i > 0 else False
    for replacement in ("yes", "no"):
        if (replacement == "yes") == held:
            replaced = [*ans[:i], replacement, *ans[i + 1 :]]
            assert rising_edges(replaced) == rising_edges(ans)
