"""Scoring a detector's keyframes against reference keyframes: pure functions, the sim
reference read from an episode (`ground_truth_of`) and the reviewed one read from a sidecar
(`load_reviewed_reference`).

A reference is either a person's reviewed keyframes (sidecars with review status
accepted/edited) or, for sim episodes, the rising edges of the `/bpp/ground_truth` signal
sampled at the task's query rate (the same schedule and keyframe cap labeling uses).

Edges are matched one to one: a detected keyframe d and a reference keyframe r may pair
when |d - r| <= tau. `match_keyframes` scans both lists in time order and pairs the earliest
unmatched detected and reference keyframes that are within tau of each other; because every
keyframe has the same window, this greedy scan finds a maximum matching (the property test
checks it against brute force) and, among maximum matchings, pairs keyframes in time order.
Matched pairs are true positives, unmatched detections false positives, unmatched references
false negatives.

Conventions: precision is 1 when nothing was detected, recall is 1 when there is nothing to
find (so an episode with no keyframes on either side scores 1/1/1), F1 is 0 when precision
and recall are both 0. Overall scores are micro-averaged: counts are summed over episodes
before the ratios are taken, and the mean onset offset (detected - reference, s) is over all
matched pairs. Per-query agreement compares the detector's answers (unknown skipped) with the
reference's phi at the same query time (the newest reference value at or before it).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_schemas import sidecar as sc
from data_schemas.errors import BppError
from data_schemas.sidecar import Answer
from data_schemas.tasks import Task
from data_schemas.text_table import text_table
from labeler.errors import ScoreError
from labeler.schedule import effective_answers, rising_edges

NS_PER_S = 1_000_000_000


@dataclass(frozen=True)
class Reference:
    """What a detector is scored against, for one episode.

    `keyframes_ns`: reference keyframe times, ns, increasing. `phi_times_ns` / `phi`: a
    reference yes/no series (times increasing, ns) or empty when none is known (edited
    sidecars record keyframes, not a per-query phi).
    """

    keyframes_ns: tuple[int, ...]
    phi_times_ns: tuple[int, ...] = ()
    phi: tuple[bool, ...] = ()


@dataclass(frozen=True)
class Detection:
    """A detector's output on one episode: keyframes, query times (ns) and answers."""

    keyframes_ns: tuple[int, ...]
    times_ns: tuple[int, ...] = ()
    answers: tuple[Answer, ...] = ()


@dataclass(frozen=True)
class Counts:
    """Additive tallies: edge tp/fp/fn, sum of matched offsets (s), queries compared/agreeing."""

    tp: int = 0
    fp: int = 0
    fn: int = 0
    offset_sum_s: float = 0.0
    compared: int = 0
    agreed: int = 0
    queries: int = 0
    unknown: int = 0

    def __add__(self, other: Counts) -> Counts:
        return Counts(
            self.tp + other.tp,
            self.fp + other.fp,
            self.fn + other.fn,
            self.offset_sum_s + other.offset_sum_s,
            self.compared + other.compared,
            self.agreed + other.agreed,
            self.queries + other.queries,
            self.unknown + other.unknown,
        )


@dataclass(frozen=True)
class Score:
    """Ratios from `Counts`. `mean_offset_s` is None without matches, `agreement` None when
    no query could be compared."""

    counts: Counts
    precision: float
    recall: float
    f1: float
    mean_offset_s: float | None
    agreement: float | None

    def to_json(self) -> dict[str, object]:
        c = self.counts
        return {
            "tp": c.tp,
            "fp": c.fp,
            "fn": c.fn,
            "precision": self.precision,
            "recall": self.recall,
            "f1": self.f1,
            "mean_offset_s": self.mean_offset_s,
            "agreement": self.agreement,
            "queries_compared": c.compared,
            "queries": c.queries,
            "unknown": c.unknown,
        }


def match_keyframes(
    detected_ns: Sequence[int], reference_ns: Sequence[int], tau_ns: int
) -> list[tuple[int, int]]:
    """Maximum one-to-one matching of keyframes within ±`tau_ns`: (detected i, reference j)
    index pairs in time order. Both inputs must be sorted ascending."""
    if tau_ns < 0:
        raise ValueError(f"tau must not be negative, got {tau_ns}")
    pairs: list[tuple[int, int]] = []
    i = j = 0
    while i < len(detected_ns) and j < len(reference_ns):
        d, r = detected_ns[i], reference_ns[j]
        if abs(d - r) <= tau_ns:
            pairs.append((i, j))
            i += 1
            j += 1
        elif d < r:
            i += 1  # too early for r, hence for every later reference too
        else:
            j += 1  # r is too early for d, hence for every later detection too
    return pairs


def phi_at(times_ns: Sequence[int], phi: Sequence[bool], t_ns: int) -> bool | None:
    """The newest reference value at or before `t_ns`; None before the first one."""
    i = int(np.searchsorted(np.asarray(times_ns, dtype=np.int64), t_ns, side="right")) - 1
    return None if i < 0 else bool(phi[i])


def episode_counts(detection: Detection, reference: Reference, tau_s: float) -> Counts:
    """Tallies of one episode (see the module docstring for the matching rule)."""
    tau_ns = round(tau_s * NS_PER_S)
    det, ref = sorted(detection.keyframes_ns), sorted(reference.keyframes_ns)
    pairs = match_keyframes(det, ref, tau_ns)
    offset = sum((det[i] - ref[j]) / NS_PER_S for i, j in pairs)
    compared = agreed = 0
    if reference.phi_times_ns:
        for t, a in zip(detection.times_ns, detection.answers, strict=True):
            truth = phi_at(reference.phi_times_ns, reference.phi, t)
            if a == "unknown" or truth is None:
                continue
            compared += 1
            agreed += (a == "yes") == truth
    return Counts(
        tp=len(pairs),
        fp=len(det) - len(pairs),
        fn=len(ref) - len(pairs),
        offset_sum_s=offset,
        compared=compared,
        agreed=agreed,
        queries=len(detection.answers),
        unknown=sum(a == "unknown" for a in detection.answers),
    )


def score(counts: Counts) -> Score:
    """Precision, recall, F1, mean offset and agreement from tallies."""
    c = counts
    precision = c.tp / (c.tp + c.fp) if c.tp + c.fp else 1.0
    recall = c.tp / (c.tp + c.fn) if c.tp + c.fn else 1.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return Score(
        counts=c,
        precision=precision,
        recall=recall,
        f1=f1,
        mean_offset_s=c.offset_sum_s / c.tp if c.tp else None,
        agreement=c.agreed / c.compared if c.compared else None,
    )


def overall(per_episode: Sequence[Counts]) -> Score:
    """Micro-averaged score over episodes."""
    total = Counts()
    for c in per_episode:
        total = total + c
    return score(total)


def ground_truth_reference(
    query_times_ns: Sequence[int],
    gt_times_ns: Sequence[int],
    gt_values: Sequence[bool],
    cap: int | None = None,
) -> Reference:
    """The sim reference: ground truth sampled at the query schedule, rising edges (first
    `cap` kept, as labeling does), and the full ground-truth series as phi."""
    sampled: list[Answer] = []
    for t in query_times_ns:
        v = phi_at(gt_times_ns, gt_values, t)
        sampled.append("yes" if v else "no")
    edges = rising_edges(sampled, cap)
    return Reference(
        keyframes_ns=tuple(int(query_times_ns[k]) for k in edges),
        phi_times_ns=tuple(int(t) for t in gt_times_ns),
        phi=tuple(bool(v) for v in gt_values),
    )


def reviewed_reference(side: sc.Sidecar, keep_phi: bool) -> Reference:
    """The keyframes a person reviewed in `side` as a reference.

    phi is the sidecar's answers when it was accepted (the person kept the edges they give)
    and `keep_phi`; an edited sidecar has none (its keyframes no longer follow the
    answers). `keep_phi=False` drops it, for when the same answers are the detector being
    scored.
    """
    phi: tuple[bool, ...] = ()
    times: tuple[int, ...] = ()
    if keep_phi and side.review.status == "accepted":
        times = tuple(q.t_ns for q in side.queries)
        phi = tuple(effective_answers([q.answer for q in side.queries]))
    return Reference(tuple(k.t_ns for k in side.keyframes), times, phi)


def load_reviewed_reference(path: Path, keep_phi: bool) -> tuple[Reference, sc.Sidecar]:
    """The `reviewed_reference` of the sidecar file at `path`, and the sidecar. Raises
    ScoreError when it is unreadable or not reviewed yet."""
    try:
        side = sc.load(path)
    except BppError as e:
        raise ScoreError(str(e)) from None
    if not side.human_reviewed:
        raise ScoreError(
            f"{path}: not reviewed yet; review it in bpp-view or use --against ground-truth"
        )
    return reviewed_reference(side, keep_phi), side


def ground_truth_series(episode_path: Path, task: Task) -> tuple[list[int], list[bool], list[int]]:
    """(gt times ns, signal values, query times ns at the task rate) of a sim episode."""
    from data_schemas.readers import open_episode  # here: `bpp-label score --help` needs none
    from labeler.plan import schedule_for

    if not task.signal:
        raise ScoreError(
            f"task {task.name} has no ground-truth signal; use --against reviewed or give the "
            "task a 'signal' in --task-file"
        )
    with open_episode(episode_path) as ep:
        records = ep.ground_truth()
        if not records or task.signal not in records[0][1]["signals"]:
            raise ScoreError(
                f"{episode_path}: no ground-truth signal {task.signal!r}; it was not recorded "
                "for this task"
            )
        cameras = ep.select_cameras(task.cameras)
        times = schedule_for(ep, cameras, task.rate_hz)
    gt_t = [t for t, _ in records]
    gt_v = [bool(r["signals"].get(task.signal, False)) for _, r in records]
    return gt_t, gt_v, times


def ground_truth_of(episode_path: Path, task: Task) -> Reference:
    """The sim reference of the episode at `episode_path` (`ground_truth_reference` of its
    recorded signal at the task's query schedule). Raises ScoreError, EpisodeError."""
    gt_t, gt_v, times = ground_truth_series(episode_path, task)
    return ground_truth_reference(times, gt_t, gt_v, task.max_keyframes)


def detection_from_answers(
    times_ns: Sequence[int], answers: Sequence[Answer], cap: int | None = None
) -> Detection:
    """A detector's keyframes as labeling derives them: rising edges of its answers."""
    edges = rising_edges(answers, cap)
    return Detection(
        keyframes_ns=tuple(int(times_ns[k]) for k in edges),
        times_ns=tuple(int(t) for t in times_ns),
        answers=tuple(answers),
    )


def _fmt(v: float | None, digits: int = 2) -> str:
    return "-" if v is None else f"{v:.{digits}f}"


def table(
    rows: Sequence[tuple[str, Score]],
    first: str = "episode",
    extra: Mapping[str, Sequence[str]] | None = None,
) -> str:
    """Plain-text fixed-width table: one row per (name, score), then the `extra` columns
    (header -> one cell per row; `score --compare` puts each variant's cost there)."""
    extra = extra or {}
    header = (
        first, "tp", "fp", "fn", "prec", "recall", "F1", "offset_s", "agree", "queries",
        *extra,
    )  # fmt: skip
    cells: list[list[str]] = []
    for k, (name, s) in enumerate(rows):
        c = s.counts
        cells.append(
            [
                name,
                str(c.tp),
                str(c.fp),
                str(c.fn),
                _fmt(s.precision),
                _fmt(s.recall),
                _fmt(s.f1),
                _fmt(s.mean_offset_s, 3),
                _fmt(s.agreement, 3),
                str(c.queries),
                *(col[k] for col in extra.values()),
            ]
        )
    return text_table(header, cells)
