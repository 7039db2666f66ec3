"""What an episode's answers become: its sidecar (keyframes from the rising edges, complete or
not) and, on a forced relabel, the review history of the file it replaces; and the one rule
that says whether a sidecar already on disk is current (`up_to_date`), shared by the engine
and the batch stage so that the batch submits exactly what the engine would otherwise send."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from datetime import UTC, datetime
from pathlib import Path

from data_schemas import sidecar as sc
from data_schemas.errors import SidecarConflict
from data_schemas.tasks import Task
from labeler.plan import EpisodePlan
from labeler.records import EpisodeResult, LabelConfig
from labeler.schedule import rising_edges
from labeler.vlm.base import VlmBackend


def labeler_info(
    backend: VlmBackend, params: dict[str, str], cfg: LabelConfig, cameras: Sequence[str]
) -> sc.LabelerInfo:
    """The settings an episode's queries are made with: what its sidecar records and what a
    sidecar on disk must match to be kept. `params` is `backend.params()`; `cameras` the
    topics selected in the episode."""
    return sc.LabelerInfo(
        backend=backend.name,
        model=backend.model,
        rate_hz=cfg.rate_hz,
        cameras=tuple(cameras),
        use_previous=cfg.task.use_previous,
        params=tuple(sorted(params.items())),
        # Backends that send to a server say which (`scheme://host[:port]`); others have none.
        server=getattr(backend, "server", None),
    )


def same_labeling(
    existing: sc.Sidecar,
    detector: sc.LabelerInfo,
    prompt_sha256: str,
    episode_sha256: Callable[[], str],
) -> bool:
    """`existing` was labeled with these settings and prompt from these episode bytes, so
    its answers still hold. `episode_sha256` is called last, only when the rest matches,
    because hashing reads the whole episode."""
    return (
        existing.detector == detector
        and existing.task.prompt_sha256 == prompt_sha256
        and existing.episode.sha256 == episode_sha256()
    )


def up_to_date(
    existing: sc.Sidecar | None,
    detector: sc.LabelerInfo,
    prompt_sha256: str,
    episode_sha256: Callable[[], str],
    force: bool,
) -> bool:
    """The sidecar on disk needs no labeling: not `force`d, complete, and `same_labeling`."""
    return (
        existing is not None
        and not force
        and existing.complete
        and same_labeling(existing, detector, prompt_sha256, episode_sha256)
    )


def write_sidecar(
    path: Path,
    out_path: Path,
    existing: sc.Sidecar | None,
    plan: EpisodePlan,
    queries: Sequence[sc.Query],
    detector: sc.LabelerInfo,
    ep_ref: sc.EpisodeRef,
    est_tokens: int,
    task: Task,
    force: bool,
) -> EpisodeResult:
    """Write the sidecar of `queries` (answers in query order) at `out_path` and say what
    happened: keyframes are the rising edges of the answers, the sidecar is complete when
    none is unknown. Each labeling is a new `generation` of the sidecar. A forced relabel
    replaces the file on disk (its review history kept, a reviewed file backed up beside it
    under a name never used before); otherwise the save is compare-and-swap on `existing`,
    the record as loaded: the file must still hold the bytes it was read from (a file
    deleted and labeled again by another run meanwhile is not overwritten)."""
    edges = rising_edges([q.answer for q in queries], task.max_keyframes)
    keyframes = tuple(sc.Keyframe(plan.times_ns[k], plan.steps[k], "vlm") for k in edges)
    complete = all(q.answer != "unknown" for q in queries)
    new = sc.Sidecar(
        episode=ep_ref,
        task=sc.TaskRef(task.name, task.prompt_sha256),
        detector=detector,
        queries=tuple(queries),
        keyframes=keyframes,
        complete=complete,
        review=sc.Review(),
        generation=sc.new_generation(),
    )
    result = EpisodeResult(
        path,
        "labeled" if complete else "incomplete",
        queries=len(queries),
        new=sum(not q.cached for q in queries),
        cached=sum(q.cached for q in queries),
        unknown=sum(q.answer == "unknown" for q in queries),
        keyframes=len(keyframes),
        tokens=sum(q.tokens for q in queries if not q.cached),
        images=plan.n_images,
        frames_fetched=plan.frames_fetched,
        est_tokens=est_tokens,
    )
    try:
        if force:
            ow = sc.overwrite_with(out_path, lambda cur: _relabeled(new, cur))
            result.replaced_review = ow.replaced_review
            result.backup = "" if ow.backup is None else str(ow.backup)
        else:
            sc.save(out_path, new, existing)
    except SidecarConflict as e:
        result.status = "conflict"
        result.message = f"{e}; run again to relabel"
        return result
    if not complete:
        result.message = (
            f"{path}: {result.unknown} unanswered queries; run again to retry exactly those"
        )
    return result


def _relabeled(new: sc.Sidecar, current: sc.Sidecar | None) -> sc.Sidecar:
    """`new` with the review history of the sidecar on disk kept (a forced relabel).

    The reviewed keyframes it replaces are listed in the history (op "relabel_dropped",
    with their step and time), so they can be restored from the file itself; the whole
    replaced file is also kept beside it (`sidecar.overwrite_with`).
    """
    if current is None or not current.human_reviewed:
        return new
    stamp = datetime.now(UTC).isoformat(timespec="seconds")
    rev = current.review.revision + 1
    history = (
        *current.review.history,
        *(sc.Edit("relabel_dropped", k.step, k.t_ns, stamp, rev) for k in current.keyframes),
        sc.Edit("relabel", -1, 0, stamp, rev),
    )
    return dataclasses.replace(new, review=sc.Review("unreviewed", 0, history))
