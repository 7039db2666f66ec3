"""Episodes as arrays for training: actions, proprio, cached frames, task vector, keyframes.

Everything is read once per run at startup; the training loop then only indexes arrays and
memory-mapped frames.
"""

from __future__ import annotations

import json
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from data_schemas.episode import Episode, StreamNames, vector_from_msg
from data_schemas.errors import BppError, EpisodeError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import open_episode
from data_schemas.readers.lerobot_keyframes import exported_keyframes
from data_schemas.sidecar import load as load_sidecar
from data_schemas.sidecar import sidecar_path
from data_schemas.tasks import Task
from trainer.core.config import METHODS, Method, TrainConfig
from trainer.data.frame_cache import CachedFrames, cached_frames
from trainer.data.sources import PER_EPISODE, Sources, episode_sources, pick_cameras


class DatasetError(BppError):
    """The episodes cannot make a training set (missing sidecar, mismatched dims, ...)."""


@dataclass(frozen=True)
class EpisodeArrays:
    """One episode, ready for sampling. Times are ns on the episode clock.

    `actions`: (S, A) float32 at `action_times` (S,); `proprio`: (P, D) float32 at
    `proprio_times`; `cameras[c]`: cached frames of camera c; `task_vector`: (V,) float32
    (V may be 0); `keyframes_ns`: (K,) int64 keyframe query times from the sidecar
    (bpp only, else empty); `oracle`: (O, Do) float32 at `oracle_times` (oracle only).
    """

    path: Path
    sha256: str
    start_ns: int
    end_ns: int
    action_times: np.ndarray
    actions: np.ndarray
    proprio_times: np.ndarray
    proprio: np.ndarray
    cameras: tuple[CachedFrames, ...]
    task_vector: np.ndarray
    keyframes_ns: np.ndarray
    oracle_times: np.ndarray
    oracle: np.ndarray
    #: The VLM backend that labeled the keyframes (the sidecar's `detector.backend`; bpp).
    label_backend: str = ""
    #: The server it was sent to (the sidecar's `detector.server`; None: the provider's).
    label_server: str | None = None
    #: The topics the arrays were read from (`trainer.data.sources`).
    sources: Sources = field(default_factory=lambda: Sources("", "", ()))
    #: How the episode's format names them (a LeRobot column, an ALOHA HDF5 path).
    names: StreamNames = field(default_factory=StreamNames)
    #: The folder the episode was found under (--sidecars mirrors paths relative to it).
    root: Path = Path()


def _vectors(ep: Episode, topic: str) -> tuple[np.ndarray, np.ndarray]:
    """(S,) int64 log times, ns, and (S, D) float32 vectors of `topic`."""
    times, rows = [], []
    name = ep.own_name(topic)
    for t, msg in ep.reader.iter_topic(topic):
        times.append(t)
        try:
            rows.append(vector_from_msg(msg))
        except EpisodeError as e:
            raise EpisodeError(
                f"{ep.path}: {name}: {e}; name another with --action-topic/--proprio-topic"
            ) from None
    if not rows:
        raise EpisodeError(f"{ep.path}: {name} has no messages; record the episode again")
    dims = {r.shape[0] for r in rows}
    if len(dims) != 1:
        raise EpisodeError(f"{ep.path}: {name} messages have different lengths {sorted(dims)}")
    return np.asarray(times, dtype=np.int64), np.stack(rows).astype(np.float32)


def _task_vector(ep: Episode) -> np.ndarray:
    raw = ep.metadata("bpp.episode").get("task_vector", "[]")
    try:
        vec = json.loads(raw)
        arr = np.asarray(vec, dtype=np.float32).reshape(-1)
    except (ValueError, TypeError):
        raise EpisodeError(
            f"{ep.path}: metadata bpp.episode task_vector is not a JSON list "
            "of numbers; record the episode again"
        ) from None
    return arr


def _keyframes(
    path: Path, sha256: str, task: Task, sidecar_dir: Path | None = None, root: Path | None = None
) -> tuple[np.ndarray, str, str | None]:
    """Keyframe times (K,) int64 ns from the episode's sidecar, its labeling backend and
    server; with no sidecar, a LeRobot episode's `bpp_keyframe_<task>` column as `bpp-label
    export --to lerobot` wrote it (backend "")."""
    sc_path = sidecar_path(path, task.name, sidecar_dir, root)
    if not sc_path.exists():
        exported = exported_keyframes(path, task.name)
        if exported is not None:
            return exported, "", None
        raise DatasetError(
            f"{path}: no sidecar {sc_path.name}; run `bpp-label {path} --task {task.name}` first"
        )
    sc = load_sidecar(sc_path)
    if sc.episode.sha256 != sha256:
        raise DatasetError(
            f"{sc_path}: labels a different version of the episode (sha256 "
            f"mismatch); relabel with `bpp-label {path} --task {task.name}`"
        )
    if not sc.complete and not sc.human_reviewed:
        print(
            f"warning: {sc_path}: incomplete ({sc.n_unknown} unknown answers); using the "
            "keyframes found so far",
            file=sys.stderr,
        )
    # Human-reviewed keyframes are taken as they are: no cap or re-derivation here.
    times = np.asarray([k.t_ns for k in sc.keyframes], dtype=np.int64)
    return times, sc.detector.backend, sc.detector.server


def _oracle(ep: Episode) -> tuple[np.ndarray, np.ndarray]:
    if not ep.has_ground_truth():
        raise DatasetError(
            f"{ep.path}: no /bpp/ground_truth topic; --method oracle needs sim "
            "episodes (bpp-sim record)"
        )
    recs = ep.ground_truth()
    rows = []
    for t, rec in recs:
        o = rec.get("oracle")
        if not isinstance(o, list):
            raise DatasetError(f"{ep.path}: /bpp/ground_truth at t={t} has no 'oracle' list")
        rows.append(np.asarray(o, dtype=np.float32))
    dims = {r.shape for r in rows}
    if len(dims) != 1:
        raise DatasetError(f"{ep.path}: oracle vectors change length within the episode")
    return np.asarray([t for t, _ in recs], dtype=np.int64), np.stack(rows)


def choose_cameras(first: Episode, override: tuple[str, ...]) -> tuple[str, ...]:
    """`override` (the --camera flags) checked against the episode, else its colour cameras."""
    return pick_cameras(first, override)


def load_episode(
    path: Path,
    task: Task,
    method: Method,
    cameras: tuple[str, ...],
    size: int,
    cache_dir: Path,
    sidecar_dir: Path | None = None,
    root: Path | None = None,
    action_topic: str | None = None,
    proprio_topic: str | None = None,
    like: Sources | None = None,
    sha256: str | None = None,
    from_run: bool = False,
) -> EpisodeArrays:
    """Read one episode (and its sidecar for bpp). Raises `BppError` naming the file.

    Sidecars are read beside the episode, or under `sidecar_dir` mirroring the episode's path
    relative to `root` (as `bpp-label --out` writes them). `action_topic`/`proprio_topic`:
    as `TrainConfig` holds them (`trainer.data.sources.pick_topic`); `like`: the sources of the
    run's first episode, which this one's must equal. `sha256`: the episode's, when the
    caller hashed it already. `from_run`: the topics are a trained run's (bpp-eval), so
    errors say so instead of naming bpp-train's flags.
    """
    needs = METHODS[method]
    sha = sha256 or episode_sha256(path)
    with open_episode(path) as ep:
        src = episode_sources(ep, cameras, action_topic, proprio_topic, like, from_run)
        a_t, a = _vectors(ep, src.action)
        p_t, p = _vectors(ep, src.proprio)
        cams = tuple(cached_frames(ep, sha, c, size, cache_dir) for c in cameras)
        kf, backend, server = (
            _keyframes(path, sha, task, sidecar_dir, root)
            if needs.keyframes
            else (np.zeros(0, np.int64), "", None)
        )
        if needs.oracle:
            o_t, o = _oracle(ep)
        else:
            o_t, o = np.zeros(0, np.int64), np.zeros((0, 0), np.float32)
        return EpisodeArrays(
            path=path,
            sha256=sha,
            start_ns=ep.start_ns,
            end_ns=ep.end_ns,
            action_times=a_t,
            actions=a,
            proprio_times=p_t,
            proprio=p,
            cameras=cams,
            task_vector=_task_vector(ep),
            keyframes_ns=kf,
            oracle_times=o_t,
            oracle=o,
            label_backend=backend,
            label_server=server,
            sources=src,
            names=ep.names,
            root=root if root is not None else path.parent,
        )


def with_sources(cfg: TrainConfig, first: Sources) -> TrainConfig:
    """`cfg` recording the action and proprio topics its first episode gave (so evaluation
    reads the same); a run saved before runs recorded them (`PER_EPISODE`) keeps that."""
    return cfg.replace(
        action_topic=first.action if cfg.action_topic != PER_EPISODE else PER_EPISODE,
        proprio_topic=first.proprio if cfg.proprio_topic != PER_EPISODE else PER_EPISODE,
    )


def check_dims(eps: list[EpisodeArrays]) -> None:
    """All episodes must agree on action, proprio, task-vector and oracle sizes."""
    first = eps[0]
    for e in eps[1:]:
        for name, a, b in (
            ("action", e.actions.shape[1], first.actions.shape[1]),
            ("proprio", e.proprio.shape[1], first.proprio.shape[1]),
            ("task vector", e.task_vector.shape[0], first.task_vector.shape[0]),
            ("oracle", e.oracle.shape[1], first.oracle.shape[1]),
        ):
            if a != b:
                raise DatasetError(
                    f"{e.path}: {name} size {a} differs from {b} in "
                    f"{first.path}; train on episodes of one robot and task"
                )
