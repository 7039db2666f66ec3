"""Which recorded episodes `bpp-eval RUN --offline` scores, and loading them as the run
was trained to read them.

By default: the run's own held-out episodes, as bpp-train recorded them in
RUN/config.json (`val_episodes`: absolute path, sha256 and the folder each was found
under, so sidecars under the run's --sidecars folder are found again). With DATA: the
episodes under those paths, sidecars beside them or under --sidecars as in bpp-train.
Episodes are loaded with the run's config (cameras, image size, method, topics), frames
from the run's frame cache.
"""

from __future__ import annotations

import dataclasses
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from data_schemas.errors import BppError
from data_schemas.files import read_json
from data_schemas.readers import format_of
from data_schemas.sidecar import load as load_sidecar
from data_schemas.sidecar import sidecar_path
from data_schemas.tasks import BUILTIN_TASKS, Task
from trainer.core.checkpoint import INDEX
from trainer.core.config import TrainConfig
from trainer.data.dataset import Stats
from trainer.data.episodes import EpisodeArrays


class OfflineError(BppError):
    """The run or the episodes cannot be evaluated offline; the message says the fix."""


@dataclass(frozen=True)
class Source:
    """Where the episodes come from. `kind`: "held-out" (the run's own) or "data" (DATA);
    `paths`: what discovery searches; `found_under`: each held-out episode's folder;
    `sidecar_dir`: --sidecars (None: beside the episodes); `recorded_sha`: the sha256
    bpp-train recorded per held-out path."""

    kind: Literal["held-out", "data"]
    paths: tuple[Path, ...]
    found_under: dict[Path, Path]
    sidecar_dir: Path | None
    recorded_sha: dict[Path, str]


def check_run_folder(run_dir: Path) -> None:
    """Refuse a RUN that is no bpp-train run folder, naming the fix."""
    if not run_dir.exists():
        raise OfflineError(f"{run_dir}: no such folder; pass a bpp-train run folder (its --out)")
    if not run_dir.is_dir():
        raise OfflineError(f"{run_dir}: a file, not a run folder; pass bpp-train's --out folder")
    if not (run_dir / INDEX).exists():
        raise OfflineError(
            f"{run_dir}: not a bpp-train run (no {INDEX}); pass the --out folder of a "
            "trained run, or train first"
        )


def run_task(name: str) -> Task:
    """The run's task; only its name is read offline (sidecar file names), so a custom
    task needs no task file here."""
    return BUILTIN_TASKS.get(name) or Task(name=name, prompt="")


def _run_doc(run_dir: Path) -> dict[str, Any]:
    path = run_dir / "config.json"
    doc = read_json(
        path,
        OfflineError,
        missing=f"{path}: missing, so the run's held-out episodes are unknown; pass --offline DATA",
        unreadable=lambda e: f"{path}: unreadable ({e}); pass --offline DATA",
    )
    if not isinstance(doc, dict):
        raise OfflineError(f"{path}: not a run config; pass --offline DATA")
    return doc


def heldout_source(run_dir: Path, sidecar_dir: Path | None, cfg: TrainConfig) -> Source:
    """The run's held-out episodes (sidecars under `sidecar_dir`, else where the run read
    them). Raises OfflineError when the run held none out or they are gone."""
    doc = _run_doc(run_dir)
    rows = doc.get("val_episodes")
    if rows is None:
        raise OfflineError(
            f"{run_dir}: records no held-out episodes (trained before bpp-train recorded "
            "them); pass --offline DATA with episodes it did not train on"
        )
    if not rows:
        raise OfflineError(
            f"{run_dir}: held out no episodes (too few for --val-fraction "
            f"{cfg.val_fraction:g}); pass --offline DATA, or train with --val-episodes N"
        )
    paths, under, sha = [], {}, {}
    for r in rows:
        p = Path(str(r.get("path", ""))) if isinstance(r, dict) else Path()
        if not p.name:
            raise OfflineError(f"{run_dir / 'config.json'}: val_episodes damaged; pass DATA")
        if not p.exists() and format_of(p) is None:
            raise OfflineError(
                f"{p}: held-out episode of {run_dir} is gone (moved or deleted); "
                "pass --offline DATA with where it is now"
            )
        paths.append(p)
        under[p] = Path(str(r.get("root") or p.parent))
        sha[p] = str(r.get("sha256", ""))
    if sidecar_dir is None and cfg.sidecar_dir:
        sidecar_dir = Path(cfg.sidecar_dir)
    return Source("held-out", tuple(paths), under, sidecar_dir, sha)


def data_source(paths: tuple[Path, ...], sidecar_dir: Path | None) -> Source:
    """DATA as bpp-train reads it (sidecars beside the episodes unless `sidecar_dir`)."""
    return Source("data", paths, {}, sidecar_dir, {})


def load_source(
    source: Source,
    cfg: TrainConfig,
    task: Task,
    cameras: tuple[str, ...],
    cache_dir: Path,
    stats: Stats,
    skipped: list[str] | None = None,
) -> list[EpisodeArrays]:
    """The usable episodes of `source`, loaded as the run reads them; unusable ones are
    reported one line each on stderr, and to `skipped`, and skipped. Raises OfflineError
    (or the loader's DatasetError) when none is usable or they do not fit the run."""
    from trainer.train.loop import load_episodes

    sc = str(source.sidecar_dir) if source.sidecar_dir is not None else None
    eps, _ = load_episodes(
        list(source.paths),
        cfg.replace(sidecar_dir=sc),
        task,
        cache_dir,
        cameras,
        found_under=source.found_under,
        skipped=skipped,
        prog="bpp-eval",
    )
    for e in eps:
        want = source.recorded_sha.get(e.path)
        if want and want != e.sha256:
            print(
                f"bpp-eval: warning: {e.path} changed since it was held out (sha256 differs)",
                file=sys.stderr,
            )
    check_fits_run(eps, stats)
    return eps


def check_fits_run(eps: list[EpisodeArrays], stats: Stats) -> None:
    """Refuse episodes whose action, proprio, task-vector or oracle sizes differ from the
    run's (another robot or task)."""
    for e in eps:
        for name, got, want in (
            ("action", e.actions.shape[1], stats.action_dim),
            ("proprio", e.proprio.shape[1], stats.proprio_dim),
            ("task vector", e.task_vector.shape[0], stats.task_dim),
            ("oracle", e.oracle.shape[1] if e.oracle.size else 0, stats.oracle_dim),
        ):
            if got != want:
                raise OfflineError(
                    f"{e.path}: {name} size {got}, but the run was trained on {want}; "
                    "evaluate on episodes of the robot and task it was trained on"
                )


def capped(e: EpisodeArrays, max_keyframes: int) -> EpisodeArrays:
    """`e` with at most the first `max_keyframes` keyframes: what the policy reads (later
    ones are dropped at inference too, `trainer.policy.loaded`)."""
    if e.keyframes_ns.size <= max_keyframes:
        return e
    return dataclasses.replace(e, keyframes_ns=e.keyframes_ns[:max_keyframes])


def episode_keyframes(
    e: EpisodeArrays, task: Task, sidecar_dir: Path | None, loaded: bool
) -> np.ndarray | None:
    """(K,) int64 keyframe times, ns on the episode's clock: the loaded ones (`loaded`: a
    keyframe method's episodes), else read from the episode's sidecar when there is one
    for this version of the episode; None when unknown (no sidecar)."""
    if loaded:
        return e.keyframes_ns
    path = sidecar_path(e.path, task.name, sidecar_dir, e.root)
    try:
        sc = load_sidecar(path)
    except (BppError, OSError):
        return None
    if sc.episode.sha256 != e.sha256:
        return None
    return np.asarray([k.t_ns for k in sc.keyframes], np.int64)


def trained_shas(meta: dict[str, Any]) -> set[str]:
    """sha256 of the episodes the run trained on (its checkpoint index's `episodes`)."""
    rows = meta.get("episodes", [])
    return {str(r.get("sha256")) for r in rows if isinstance(r, dict)}


def display(path: Path) -> str:
    """How the report names an episode: its path relative to the working folder when it
    lies below it, else absolute."""
    a = os.path.abspath(path)
    rel = os.path.relpath(a)
    return a if rel.startswith("..") else rel
