"""Keyframe edits as pure functions: Sidecar in, new Sidecar out.

Each edit sets `review.status` ("edited", or "accepted" for `accept`) and appends an
`Edit(op, step, t_ns, time, revision)` to `review.history`, where `revision` is the one
the save will produce (loaded revision + 1; `data_schemas.sidecar.save` bumps it). Human
keyframes carry `source="human"`. Edits never touch queries or the detector record.
Times are ns on the episode clock.

`undo` is an edit too: it puts back the keyframes and review status from before an earlier
edit and appends `Edit("undo", ...)` naming that edit's step and time, so an undo is a new
revision in the history, never a rewind of it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Literal

from data_schemas.errors import BppError
from data_schemas.sidecar import MAX_KEYFRAMES, Edit, Keyframe, Review, ReviewStatus, Sidecar

Op = Literal["add", "delete", "nudge", "accept", "undo"]
#: step index of the newest step at or before a time (Episode.step_at)
StepAt = Callable[[int], int]


class EditError(BppError):
    """An edit that cannot be applied (nothing to delete, keyframe already there, ...)."""


def iso_utc(now: datetime) -> str:
    """ISO 8601 UTC with milliseconds, e.g. `2026-12-13T01:30:00.123Z`."""
    return now.astimezone(UTC).strftime("%Y-%m-%dT%H:%M:%S.") + f"{now.microsecond // 1000:03d}Z"


def _with(
    sc: Sidecar,
    keyframes: tuple[Keyframe, ...],
    op: Op,
    step: int,
    t_ns: int,
    now: datetime,
    status: ReviewStatus = "edited",
) -> Sidecar:
    entry = Edit(op=op, step=step, t_ns=t_ns, time=iso_utc(now), revision=sc.review.revision + 1)
    review = Review(status=status, revision=sc.review.revision, history=(*sc.review.history, entry))
    return dataclasses.replace(sc, keyframes=keyframes, review=review)


def _clamp(sc: Sidecar, t_ns: int) -> int:
    return min(max(t_ns, sc.episode.start_ns), sc.episode.end_ns)


def nearest_keyframe(sc: Sidecar, t_ns: int) -> int | None:
    """Index of the keyframe nearest `t_ns` (the earlier one on a tie), or None if none."""
    if not sc.keyframes:
        return None
    return min(range(len(sc.keyframes)), key=lambda i: (abs(sc.keyframes[i].t_ns - t_ns), i))


def add_keyframe(sc: Sidecar, t_ns: int, step_at: StepAt, now: datetime) -> Sidecar:
    """Add a human keyframe at `t_ns` (clamped into the episode)."""
    t = _clamp(sc, t_ns)
    if any(k.t_ns == t for k in sc.keyframes):
        raise EditError(f"a keyframe already exists at {(t - sc.episode.start_ns) / 1e9:.3f} s")
    if len(sc.keyframes) >= MAX_KEYFRAMES:
        raise EditError(f"an episode holds at most {MAX_KEYFRAMES} keyframes")
    step = step_at(t)
    kfs = tuple(
        sorted((*sc.keyframes, Keyframe(t_ns=t, step=step, source="human")), key=lambda k: k.t_ns)
    )
    return _with(sc, kfs, "add", step, t, now)


def delete_keyframe(sc: Sidecar, t_ns: int, now: datetime) -> Sidecar:
    """Delete the keyframe nearest `t_ns`."""
    i = nearest_keyframe(sc, t_ns)
    if i is None:
        raise EditError("this episode has no keyframe to delete")
    gone = sc.keyframes[i]
    kfs = sc.keyframes[:i] + sc.keyframes[i + 1 :]
    return _with(sc, kfs, "delete", gone.step, gone.t_ns, now)


def query_period_ns(sc: Sidecar) -> int:
    """One query period, ns (from the detector's rate)."""
    return max(1, round(1e9 / sc.detector.rate_hz))


def nudge_target(sc: Sidecar, t_ns: int, direction: Literal[-1, 1]) -> int:
    """Where a keyframe at `t_ns` moves when nudged by one query: the adjacent query time
    in `direction`, or one query period away when the sidecar has no query there."""
    times = [q.t_ns for q in sc.queries]
    if direction > 0:
        later = [q for q in times if q > t_ns]
        target = later[0] if later else t_ns + query_period_ns(sc)
    else:
        earlier = [q for q in times if q < t_ns]
        target = earlier[-1] if earlier else t_ns - query_period_ns(sc)
    return _clamp(sc, target)


def nudge_keyframe(
    sc: Sidecar, t_ns: int, direction: Literal[-1, 1], step_at: StepAt, now: datetime
) -> Sidecar:
    """Move the keyframe nearest `t_ns` by one query in `direction` (-1 earlier, +1 later).

    The moved keyframe becomes `source="human"`. It may not pass or land on a neighbour.
    """
    i = nearest_keyframe(sc, t_ns)
    if i is None:
        raise EditError("this episode has no keyframe to nudge")
    old = sc.keyframes[i]
    target = nudge_target(sc, old.t_ns, direction)
    if target == old.t_ns:
        raise EditError(
            "the keyframe is already at the episode's " + ("end" if direction > 0 else "start")
        )
    neighbour = i + direction
    if 0 <= neighbour < len(sc.keyframes) and (
        (direction > 0 and target >= sc.keyframes[neighbour].t_ns)
        or (direction < 0 and target <= sc.keyframes[neighbour].t_ns)
    ):
        raise EditError("the keyframe would reach its neighbour; delete one of them instead")
    step = step_at(target)
    moved = Keyframe(t_ns=target, step=step, source="human")
    kfs = (*sc.keyframes[:i], moved, *sc.keyframes[i + 1 :])
    return _with(sc, kfs, "nudge", step, target, now)


def accept(sc: Sidecar, now: datetime) -> Sidecar:
    """Mark the episode's keyframes as reviewed and correct as they stand."""
    return _with(sc, sc.keyframes, "accept", -1, sc.episode.start_ns, now, status="accepted")


@dataclass(frozen=True)
class Before:
    """What an edit changed, as it was before: what `undo` puts back.

    `edit`: the history entry that edit appended (its op, step and time)."""

    keyframes: tuple[Keyframe, ...]
    status: ReviewStatus
    edit: Edit

    @staticmethod
    def of(old: Sidecar, new: Sidecar) -> Before:
        """What the edit that turned `old` into `new` would need to be undone."""
        return Before(old.keyframes, old.review.status, new.review.history[-1])


def undo(sc: Sidecar, before: Before, now: datetime) -> Sidecar:
    """Put back the keyframes and review status of `before`, as a new edit `undo`."""
    e = before.edit
    return _with(sc, before.keyframes, "undo", e.step, e.t_ns, now, status=before.status)
