"""Training data of a distilled detector: every labeled query of a task's sidecars.

Each query is one sample: the frames of the selected cameras at the query time ("current")
and at the previous query ("previous"; the current frame again at the first query, or when
the task shows no previous frame), labeled with the sidecar's answer (`unknown` skipped).
Episodes are split into train and held-out sets by a seeded hash of their sha256, so no
episode is on both sides.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from data_schemas import sidecar as sc
from data_schemas.errors import BppError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import open_episode
from data_schemas.tasks import Task
from trainer.distill.errors import DistillError
from trainer.distill.model import prepare_frame


@dataclass(frozen=True)
class EpisodeSamples:
    """Every query of one episode as classifier input.

    `prev`, `cur`: (Q, C, S, S, 3) uint8; `labels`: (Q,) float32 in {0, 1} (the sidecar's
    answer); `known`: (Q,) bool, False where the answer is unknown (not trained on);
    `times_ns`: (Q,) query times, ns.
    """

    path: Path
    sha256: str
    reviewed: bool
    prev: np.ndarray
    cur: np.ndarray
    labels: np.ndarray
    known: np.ndarray
    times_ns: tuple[int, ...]
    sidecar: sc.Sidecar


def episode_samples(
    path: Path, side: sc.Sidecar, task: Task, image_size: int, cameras: Sequence[str]
) -> EpisodeSamples:
    """Decode the frames of every query of `side` at `image_size` (each frame once)."""
    times = [q.t_ns for q in side.queries]
    if not times:
        raise DistillError(f"{path}: its {task.name} sidecar has no queries; relabel it")
    with open_episode(path) as ep:
        missing = [c for c in cameras if c not in ep.topics]
        if missing:
            raise DistillError(f"{path}: has no camera {missing[0]}; distill per camera set")
        cur = np.zeros((len(times), len(cameras), image_size, image_size, 3), np.uint8)
        for ci, c in enumerate(cameras):
            frame_t = [ep.frame_time_at(c, t) for t in times]
            got = ep.frames(c, sorted({t for t in frame_t if t is not None}))
            small = {t: prepare_frame(f.rgb(), image_size) for t, f in got.items()}
            for k, ft in enumerate(frame_t):
                if ft is not None:  # black before a camera's first frame
                    cur[k, ci] = small[ft]
    prev = cur.copy()
    if task.use_previous:
        prev[1:] = cur[:-1]
    return EpisodeSamples(
        path=path,
        sha256=side.episode.sha256,
        reviewed=side.human_reviewed,
        prev=prev,
        cur=cur,
        labels=np.array([q.answer == "yes" for q in side.queries], np.float32),
        known=np.array([q.answer != "unknown" for q in side.queries], bool),
        times_ns=tuple(times),
        sidecar=side,
    )


def labeled_episodes(
    items: Sequence[tuple[Path, Path]], task: Task, labels_dir: Path | None = None
) -> tuple[list[tuple[Path, sc.Sidecar]], list[str]]:
    """(episode, sidecar) for every episode with a current sidecar of `task`, and one-line
    reasons for those skipped (no sidecar, stale, other prompt)."""
    out, skipped = [], []
    for ep, root in items:
        p = sc.sidecar_path(ep, task.name, labels_dir, root)
        try:
            side = sc.load(p)
        except BppError as e:
            skipped.append(f"{e}" if p.exists() else f"{ep}: no {task.name} sidecar; label it")
            continue
        if side.episode.sha256 != episode_sha256(ep):
            skipped.append(f"{p}: the episode changed since labeling; relabel it")
            continue
        out.append((ep, side))
    return out, skipped


def split_episodes(shas: Sequence[str], val_fraction: float, seed: int) -> list[bool]:
    """Held-out flags per episode: a seeded hash order, at least one episode on each side
    when there are two or more."""
    n = len(shas)
    if n < 2 or val_fraction <= 0:
        return [False] * n
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    order = sorted(range(n), key=lambda i: hashlib.sha256(f"{seed}:{shas[i]}".encode()).digest())
    val = set(order[:n_val])
    return [i in val for i in range(n)]
