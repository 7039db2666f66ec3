"""benchmarks/shift_report.py: Table A's pre-registered rule at its exact boundaries (a gap
of 0.15 or 0.05 must count as the decimal it is, whatever the episode counts), seeds pooled
by episodes, and the two tables rendered."""

from __future__ import annotations

from types import ModuleType
from typing import Any

import pytest

from tests.support.benchmarks import load_benchmark


@pytest.fixture(scope="module")
def sr() -> ModuleType:
    return load_benchmark("shift_report")


def _cells(sr: ModuleType, n: int, *successes: int) -> dict[str, Any]:
    """One method's pooled cells: `successes` of `n` episodes on each shift, in order."""
    return {s: sr.Cell(k, n, k / n, 2) for s, k in zip(sr.SHIFTS, successes, strict=True)}


@pytest.mark.parametrize("naive_k", range(0, 86, 3))
def test_a_gap_of_exactly_the_margin_reproduces_and_exactly_the_tie_refutes(
    sr: ModuleType, naive_k: int
) -> None:
    # 100 pooled episodes a cell, Table A's count: exact 15- and 5-point gaps from every
    # third rate, among them rates where k/100 - j/100 is not 0.15 (or 0.05) in floating
    # point (naive_k 81: 0.96 - 0.81 = 0.1499999...).
    n = 100
    naive = _cells(sr, n, naive_k, naive_k, naive_k)
    # bpp +0.15 on both shifts, tied in distribution: the rule's gap is met. Whether the
    # Wilson intervals separate depends on the rates; the expectation takes them from the
    # cells, and the boundary test below pins separated cases by hand.
    ahead = _cells(sr, n, naive_k, naive_k + 15, naive_k + 15)
    separated = ahead["handover"].ci[0] > naive["handover"].ci[1]
    assert sr.verdict(naive, ahead) == ("reproduced" if separated else "inconclusive")
    # bpp only 0.05 ahead on both shifts: naive >= bpp - 0.05 holds, so refuted.
    close = _cells(sr, n, naive_k, naive_k + 5, naive_k + 5)
    assert sr.verdict(naive, close) == "refuted at this scale"
    # 0.06 ahead on both: neither.
    past = _cells(sr, n, naive_k, naive_k + 6, naive_k + 6)
    assert sr.verdict(naive, past) == "inconclusive"


def test_an_exact_margin_on_the_shifts_reproduces_where_floats_fall_short(
    sr: ModuleType,
) -> None:
    assert 96 / 100 - 81 / 100 < 0.15 and 15 / 100 - 0 / 100 >= 0.15  # the float trap
    for k in (81, 0):  # naive k/100 on the shifts, bpp k/100 + 0.15
        naive = _cells(sr, 100, 50, k, k)
        bpp = _cells(sr, 100, 50, k + 15, k + 15)
        assert bpp["handover"].ci[0] > naive["handover"].ci[1]  # separated at these rates
        assert sr.verdict(naive, bpp) == "reproduced"
    naive, bpp = _cells(sr, 100, 50, 81, 81), _cells(sr, 100, 50, 86, 86)  # 0.86 - 0.81
    assert sr.verdict(naive, bpp) == "refuted at this scale"


def test_an_in_distribution_gap_of_exactly_the_margin_is_not_a_tie(sr: ModuleType) -> None:
    # 0.35 - 0.20 is 0.1499999... in floating point; the rule asks |gap| < 0.15.
    naive = _cells(sr, 100, 20, 10, 10)
    assert sr.verdict(naive, _cells(sr, 100, 35, 90, 90)) == "inconclusive"
    assert sr.verdict(naive, _cells(sr, 100, 34, 90, 90)) == "reproduced"
    assert sr.verdict(naive, _cells(sr, 100, 6, 90, 90)) == "reproduced"  # behind is fine too
    assert sr.verdict(naive, _cells(sr, 100, 5, 90, 90)) == "inconclusive"


def test_large_gaps_with_overlapping_intervals_do_not_reproduce(sr: ModuleType) -> None:
    # 25/50 against 15/50: a 0.20 gap, but [0.37, 0.63] and [0.19, 0.44] overlap.
    naive, bpp = _cells(sr, 50, 15, 15, 15), _cells(sr, 50, 15, 25, 25)
    assert bpp["handover"].ci[0] < naive["handover"].ci[1]
    assert sr.verdict(naive, bpp) == "inconclusive"
    # The same rates on 100 episodes a cell separate.
    assert sr.verdict(_cells(sr, 100, 30, 30, 30), _cells(sr, 100, 30, 50, 50)) == "reproduced"


def test_one_shift_ahead_or_a_shift_missing_is_not_a_verdict_either_way(sr: ModuleType) -> None:
    naive = _cells(sr, 100, 30, 30, 30)
    one = _cells(sr, 100, 30, 80, 30)
    assert sr.verdict(naive, one) == "inconclusive"
    # naive ahead on one shift and 0.05 behind on the other: refuted (both within TIE).
    assert sr.verdict(naive, _cells(sr, 100, 30, 10, 35)) == "refuted at this scale"
    no_none = {s: c for s, c in _cells(sr, 100, 30, 80, 80).items() if s != "none"}
    assert sr.verdict(naive, no_none) == "not measured"


def test_seeds_pool_by_episodes(sr: ModuleType) -> None:
    cell = sr.pool([(1.0, 1.0, 10), (0.0, 0.0, 90)])
    assert (cell.successes, cell.episodes, cell.seeds) == (10, 100, 2)
    assert cell.rate == pytest.approx(0.1) and cell.score == pytest.approx(0.1)
    cell = sr.pool([(0.72, 0.85, 50), (0.62, 0.80, 50)])
    assert (cell.successes, cell.episodes) == (67, 100)
    assert cell.score == pytest.approx(0.825)
    lo, hi = cell.ci
    assert (round(lo, 2), round(hi, 2)) == (0.57, 0.75)  # Wilson 95% of 67/100


def test_table_a_renders_each_cell_the_ceilings_and_the_verdict(sr: ModuleType) -> None:
    table = {"naive": _cells(sr, 100, 30, 30, 30), "bpp": _cells(sr, 100, 30, 80, 80)}
    expert = {s: sr.Cell(50, 50, 1.0, 1) for s in sr.SHIFTS}
    lines = sr.markdown(table, expert, {"bpp": "bpp (oracle keyframes)"}, "fixed_password")
    assert lines[2].startswith("| scripted expert (privileged state) | — | **1.00** [0.93, 1.00]")
    bpp = next(line for line in lines if line.startswith("| bpp (oracle keyframes) | 2 |"))
    assert "**0.80** [0.71, 0.87] · 0.800" in bpp
    ceilings = next(line for line in lines if line.startswith("Memoryless ceilings"))
    assert "success 0.00 deterministic" in ceilings and "score 0.714" in ceilings
    assert lines[-1] == "**Verdict: reproduced.**"
    no_password = sr.markdown(table, expert, {}, "drawer_search")
    assert not any(line.startswith("Memoryless") for line in no_password)


def test_table_b_takes_only_a_trailing_demo_count_as_one(sr: ModuleType) -> None:
    c = _cells(sr, 50, 10, 20, 30)
    table = {"naive": c, "bpp": c, "bpp_n50": c, "naive_n300": c, "bpp_nocount": c}
    lines = sr.markdown_data(table, 150)
    assert [line.split(" | ")[0] for line in lines[2:5]] == ["| 50", "| 150", "| 300"]
    assert len([line for line in lines if line.startswith("| ") and "---" not in line]) == 4
    row_50 = lines[2].split(" | ")
    assert row_50[1] == "—" and row_50[3].startswith("**0.20**")  # naive_n50 was not run
