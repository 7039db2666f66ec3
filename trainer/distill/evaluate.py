"""Scoring a distilled detector on held-out episodes, as `bpp-label score` scores a labeler."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from data_schemas import sidecar as sc
from data_schemas.errors import BppError
from data_schemas.tasks import Task
from labeler import scoring
from labeler.schedule import effective_answers
from trainer.distill.data import EpisodeSamples
from trainer.distill.model import PairClassifier


@dataclass(frozen=True)
class HeldOut:
    """Scores of one held-out episode: against `reference` ("ground-truth", "reviewed" or
    "teacher", the sidecar's own answers) and per-query accuracy against the teacher."""

    path: Path
    reference: str
    counts: scoring.Counts
    teacher_accuracy: float | None


@torch.no_grad()
def predict_samples(model: PairClassifier, e: EpisodeSamples, batch: int = 64) -> np.ndarray:
    """P(YES) per query of `e`, (Q,) float."""
    out = []
    for lo in range(0, len(e.labels), batch):
        p = torch.from_numpy(e.prev[lo : lo + batch])
        c = torch.from_numpy(e.cur[lo : lo + batch])
        out.append(torch.sigmoid(model(p, c)).numpy())
    return np.concatenate(out) if out else np.zeros(0)


def _reference(e: EpisodeSamples, task: Task) -> tuple[str, scoring.Reference]:
    """The best reference an episode has: reviewed keyframes, else sim ground truth, else
    its own (teacher) answers."""
    side = e.sidecar
    if side.human_reviewed:
        # No phi: the per-query comparison with the sidecar's answers is `teacher_accuracy`.
        return "reviewed", scoring.reviewed_reference(side, keep_phi=False)
    if task.signal:
        try:
            return "ground-truth", scoring.ground_truth_of(e.path, task)
        except BppError:
            pass
    phi = tuple(effective_answers([q.answer for q in side.queries]))
    return "teacher", scoring.Reference(tuple(k.t_ns for k in side.keyframes), e.times_ns, phi)


def evaluate_episode(
    model: PairClassifier, e: EpisodeSamples, task: Task, threshold: float, tau_s: float
) -> HeldOut:
    """Detector answers on every query of `e`, scored like `bpp-label score`."""
    p = predict_samples(model, e)
    answers: list[sc.Answer] = ["yes" if v >= threshold else "no" for v in p]
    det = scoring.detection_from_answers(e.times_ns, answers, task.max_keyframes)
    kind, ref = _reference(e, task)
    known = e.known
    acc = float(((p >= threshold) == (e.labels > 0))[known].mean()) if known.any() else None
    return HeldOut(e.path, kind, scoring.episode_counts(det, ref, tau_s), acc)
