"""Edge matching and scores on constructed cases, and the greedy matching against brute force."""

from __future__ import annotations

import dataclasses
import itertools
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas import sidecar as sc
from labeler import scoring
from labeler.errors import ScoreError
from labeler.scoring import Counts, Detection, Reference
from tests.support.sidecars import make_sidecar

NS = 1_000_000_000


def s(*secs: float) -> tuple[int, ...]:
    return tuple(round(x * NS) for x in secs)


def test_known_precision_recall_and_offset() -> None:
    # references at 1, 5, 9 s; detections at 1.4 (match), 5.9 (too late at tau 0.5), 9.2
    # (match), 12 (spurious)
    c = scoring.episode_counts(Detection(s(1.4, 5.9, 9.2, 12)), Reference(s(1, 5, 9)), tau_s=0.5)
    assert (c.tp, c.fp, c.fn) == (2, 2, 1)
    sc = scoring.score(c)
    assert sc.precision == pytest.approx(0.5)
    assert sc.recall == pytest.approx(2 / 3)
    assert sc.f1 == pytest.approx(2 * 0.5 * (2 / 3) / (0.5 + 2 / 3))
    assert sc.mean_offset_s == pytest.approx((0.4 + 0.2) / 2)
    # a wider tolerance recovers the late one
    c2 = scoring.episode_counts(Detection(s(1.4, 5.9, 9.2, 12)), Reference(s(1, 5, 9)), 1.0)
    assert (c2.tp, c2.fp, c2.fn) == (3, 1, 0)


def test_one_to_one_two_detections_near_one_reference() -> None:
    c = scoring.episode_counts(Detection(s(2.0, 2.1)), Reference(s(2.05)), tau_s=1.0)
    assert (c.tp, c.fp, c.fn) == (1, 1, 0)


def test_greedy_does_not_steal_a_later_reference() -> None:
    # d=1.0 could match r=0.2 or r=1.8; d=2.5 only r=1.8: the maximum matching is 2.
    pairs = scoring.match_keyframes(s(1.0, 2.5), s(0.2, 1.8), round(0.8 * NS))
    assert pairs == [(0, 0), (1, 1)]


def test_empty_cases() -> None:
    none = scoring.score(scoring.episode_counts(Detection(()), Reference(()), 1.0))
    assert (none.precision, none.recall, none.f1, none.mean_offset_s) == (1.0, 1.0, 1.0, None)
    miss = scoring.score(scoring.episode_counts(Detection(()), Reference(s(3)), 1.0))
    assert (miss.precision, miss.recall, miss.f1) == (1.0, 0.0, 0.0)
    spur = scoring.score(scoring.episode_counts(Detection(s(3)), Reference(()), 1.0))
    assert (spur.precision, spur.recall, spur.f1) == (0.0, 1.0, 0.0)


def test_agreement_samples_reference_phi_and_skips_unknown() -> None:
    det = Detection((), s(0, 1, 2, 3, 4), ("no", "yes", "unknown", "no", "yes"))
    # phi: NO from 0.5 s, YES from 1.5 s, NO from 3.5 s; the query at 0 s precedes it
    ref = Reference((), s(0.5, 1.5, 3.5), (False, True, False))
    c = scoring.episode_counts(det, ref, 1.0)
    # compared: t=1 (yes vs NO: wrong), t=3 (no vs YES: wrong), t=4 (yes vs NO: wrong)
    assert (c.compared, c.agreed, c.unknown, c.queries) == (3, 0, 1, 5)
    assert scoring.score(c).agreement == 0.0


def test_overall_is_micro_averaged() -> None:
    a = Counts(tp=1, fp=0, fn=0, offset_sum_s=0.5)
    b = Counts(tp=1, fp=2, fn=1, offset_sum_s=-0.1)
    o = scoring.overall([a, b])
    assert o.precision == pytest.approx(2 / 4) and o.recall == pytest.approx(2 / 3)
    assert o.mean_offset_s == pytest.approx(0.2)


def test_ground_truth_reference_caps_edges_at_the_schedule() -> None:
    gt_t = s(0, 0.9, 1.2, 2.2, 3.1)
    gt_v = (False, True, False, True, False)
    q = s(0, 1, 2, 3, 4)
    ref = scoring.ground_truth_reference(q, gt_t, gt_v)
    assert ref.keyframes_ns == s(1, 3)
    assert scoring.ground_truth_reference(q, gt_t, gt_v, cap=1).keyframes_ns == s(1)


def test_detection_from_answers_uses_rising_edges() -> None:
    det = scoring.detection_from_answers(s(0, 1, 2, 3, 4), ("no", "yes", "unknown", "no", "yes"))
    assert det.keyframes_ns == s(1, 4)


def test_table_has_a_row_per_entry() -> None:
    txt = scoring.table([("ep_0", scoring.score(Counts(tp=1))), ("overall", scoring.overall([]))])
    lines = txt.splitlines()
    assert lines[0].split()[:4] == ["episode", "tp", "fp", "fn"]
    assert lines[2].startswith("ep_0") and lines[3].startswith("overall")


def test_table_lines_are_fixed_width_names_left_numbers_right() -> None:
    txt = scoring.table([("a.mcap", scoring.score(Counts(tp=1, fp=2)))], extra={"cost": ["$1"]})
    assert txt.splitlines() == [
        "episode  tp  fp  fn  prec  recall    F1  offset_s  agree  queries  cost",
        "-------  --  --  --  ----  ------  ----  --------  -----  -------  ----",
        "a.mcap    1   2   0  0.33    1.00  0.50     0.000      -        0    $1",
    ]


def test_a_reviewed_reference_keeps_phi_only_of_an_accepted_sidecar() -> None:
    side = make_sidecar(5, keyframes=(2,))
    accepted = dataclasses.replace(side, review=sc.Review("accepted"))
    ref = scoring.reviewed_reference(accepted, keep_phi=True)
    assert ref.keyframes_ns == (2 * NS,) and ref.phi == (False, False, True, False, False)
    assert ref.phi_times_ns == tuple(k * NS for k in range(5))
    assert scoring.reviewed_reference(accepted, keep_phi=False) == Reference((2 * NS,))
    edited = dataclasses.replace(side, review=sc.Review("edited"))
    assert scoring.reviewed_reference(edited, keep_phi=True) == Reference((2 * NS,))


def test_loading_a_reviewed_reference_refuses_an_unreviewed_sidecar(tmp_path: Path) -> None:
    path = tmp_path / "ep.mcap.drawer_search.keyframes.json"
    sc.save(path, make_sidecar(), None)
    with pytest.raises(ScoreError, match="not reviewed yet; review it in bpp-view"):
        scoring.load_reviewed_reference(path, keep_phi=True)
    with pytest.raises(ScoreError, match=r"missing\.json"):
        scoring.load_reviewed_reference(tmp_path / "missing.json", keep_phi=True)
    side = sc.load(path)
    sc.save(path, dataclasses.replace(side, review=sc.Review("edited")), side)
    ref, loaded = scoring.load_reviewed_reference(path, keep_phi=True)
    assert ref == Reference((2 * NS,)) and loaded.review.status == "edited"


def _brute_max(det: list[int], ref: list[int], tau: int) -> int:
    best = 0
    for k in range(min(len(det), len(ref)), 0, -1):
        for ds in itertools.combinations(range(len(det)), k):
            for rs in itertools.permutations(range(len(ref)), k):
                if all(abs(det[i] - ref[j]) <= tau for i, j in zip(ds, rs, strict=True)):
                    return k
    return best


times = st.lists(st.integers(0, 40), max_size=5, unique=True).map(sorted)


@settings(max_examples=200, deadline=None)
@given(times, times, st.integers(0, 8))
def test_greedy_matching_is_maximum_and_one_to_one(
    det: list[int], ref: list[int], tau: int
) -> None:
    pairs = scoring.match_keyframes(det, ref, tau)
    assert len({i for i, _ in pairs}) == len(pairs) == len({j for _, j in pairs})
    assert all(abs(det[i] - ref[j]) <= tau for i, j in pairs)
    assert len(pairs) == _brute_max(det, ref, tau)


@settings(max_examples=100, deadline=None)
@given(times, times)
def test_scores_are_bounded_and_counts_add_up(det: list[int], ref: list[int]) -> None:
    c = scoring.episode_counts(Detection(tuple(det)), Reference(tuple(ref)), tau_s=3e-9)
    assert c.tp + c.fp == len(det) and c.tp + c.fn == len(ref)
    sc = scoring.score(c)
    assert 0.0 <= sc.precision <= 1.0 and 0.0 <= sc.recall <= 1.0 and 0.0 <= sc.f1 <= 1.0
    if det == ref:
        assert sc.f1 == 1.0
