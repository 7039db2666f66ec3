"""Per-client review state: the episode shown, the slider time and the loaded sidecar.

A `Session` knows nothing about the GUI. Each browser tab has its own; they share one
`Catalog` and one `EpisodePool`. Saves are compare-and-swap on the sidecar the session
loaded (the very bytes it read, `data_schemas.sidecar.save`): when another tab or a labeler
run wrote the sidecar meanwhile, or it was deleted and labeled again, nothing is
overwritten, the session reloads what is on disk and says in words what changed.

Undo: each tab keeps, per episode, what its own saved edits changed (`edits.Before`), and
the content hash of the sidecar it last wrote. `undo` applies only while the tab still shows
exactly that sidecar, and saves like any edit: a new revision, compare-and-swap on the
loaded record, so an undo after another tab or a labeler run saved conflicts (and forgets
the undo steps, which no longer describe the file) instead of reverting their work.
"""

from __future__ import annotations

import bisect
import functools
import threading
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from data_schemas.errors import BppError, SidecarConflict, SidecarError
from data_schemas.hashing import episode_sha256
from data_schemas.sidecar import Query, Sidecar, describe_change, save
from viewer import edits
from viewer.catalog import Catalog, Entry, is_inside
from viewer.frames import CameraFrame, EpisodePool, FrameSource

OutcomeKind = Literal["saved", "conflict", "refused", "error"]
EditOp = Literal["add", "delete", "nudge_back", "nudge_forward", "accept", "undo"]
#: Undo steps kept per episode and tab.
MAX_UNDO = 200
NO_SIDECAR = (
    "no keyframes sidecar for this episode yet; run `bpp-label {path} --task {task}` "
    "first, then reload"
)


@dataclass(frozen=True)
class Outcome:
    """What happened to an edit, in words for the user."""

    kind: OutcomeKind
    message: str


@dataclass(frozen=True)
class QueryView:
    """The query nearest the slider and the images it showed the VLM.

    `images`: per detector camera, (camera, previous-query frame or None, current frame).
    """

    index: int
    query: Query
    previous_t_ns: int | None
    images: list[tuple[str, CameraFrame | None, CameraFrame]]


def _stat_key(path: Path) -> tuple[int, int, int]:
    """(size, mtime ns, file count) of a file or bag folder: changes when its bytes do."""
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    stats = [f.stat() for f in files]
    return (
        sum(st.st_size for st in stats),
        max((st.st_mtime_ns for st in stats), default=0),
        len(stats),
    )


@functools.lru_cache(maxsize=256)
def _cached_sha256(path: Path, _stat: tuple[int, int, int]) -> str:
    """sha256 of an episode, hashed once per content version (tabs share the result)."""
    return episode_sha256(path)


class Session:
    """One tab's state. Methods are thread-safe (GUI callbacks run on a thread pool)."""

    def __init__(
        self,
        catalog: Catalog,
        pool: EpisodePool,
        clock: Callable[[], datetime] = lambda: datetime.now(UTC),
    ) -> None:
        self.catalog = catalog
        self.pool = pool
        self.clock = clock
        self.lock = threading.RLock()
        self.entry: Entry | None = None
        self.source: FrameSource | None = None
        self.sidecar: Sidecar | None = None
        self.sidecar_error: str = ""
        self.loaded_revision: int | None = None
        self.t_ns = 0
        self.playing = False
        self.speed = 1.0
        #: sha256 of the episode's bytes, computed in the background after `open`
        self.episode_sha256: str | None = None
        #: entry key -> what this tab's saved edits changed, oldest first
        self._undo: dict[str, list[edits.Before]] = {}
        #: entry key -> content sha256 of the sidecar this tab last wrote
        self._wrote: dict[str, str] = {}

    # -- episode
    def open(self, entry: Entry) -> None:
        """Show `entry` from its start. Raises `EpisodeError` when it cannot be read."""
        with self.lock:
            source = self.pool.acquire(entry.path)
            self._release()
            self.entry, self.source = entry, source
            self.t_ns = source.episode.start_ns
            self.playing = False
            self.episode_sha256 = None
            self.reload()

    def reload(self) -> None:
        """Re-read the sidecar from disk."""
        with self.lock:
            assert self.entry is not None
            try:
                self.sidecar = self.catalog.read_sidecar(self.entry)
                self.sidecar_error = ""
            except SidecarError as e:
                self.sidecar, self.sidecar_error = None, str(e)
            self.loaded_revision = None if self.sidecar is None else self.sidecar.review.revision

    def hash_episode(self) -> str:
        """Compute (once per open) the episode's sha256; seconds for a large episode."""
        with self.lock:
            entry = self.entry
        assert entry is not None
        sha = _cached_sha256(entry.path, _stat_key(entry.path))
        with self.lock:
            if self.entry == entry:
                self.episode_sha256 = sha
        return sha

    @property
    def stale(self) -> bool:
        """True when the sidecar was made from other episode bytes than the file now has."""
        sc, sha = self.sidecar, self.episode_sha256
        return sc is not None and sha is not None and sc.episode.sha256 != sha

    def _release(self) -> None:
        if self.entry is not None:
            self.pool.release(self.entry.path)
        self.entry = self.source = self.sidecar = None

    def close(self) -> None:
        with self.lock:
            self._release()

    @property
    def start_ns(self) -> int:
        return self.source.episode.start_ns if self.source else 0

    @property
    def end_ns(self) -> int:
        return self.source.episode.end_ns if self.source else 0

    def seek(self, t_ns: int) -> int:
        """Move the slider time, clamped into the episode. Returns the new time, ns."""
        with self.lock:
            self.t_ns = min(max(int(t_ns), self.start_ns), self.end_ns)
            return self.t_ns

    # -- what is shown
    def frames(self) -> list[CameraFrame]:
        """Every camera's frame at the slider time."""
        src = self.source
        return [] if src is None else src.frames_at(self.t_ns)

    def nearest_query(self) -> QueryView | None:
        """The query nearest the slider time and the frames it sent, or None."""
        with self.lock:
            sc, src, t = self.sidecar, self.source, self.t_ns
        if sc is None or src is None or not sc.queries:
            return None
        qs = sc.queries
        j = bisect.bisect_left(qs, t, key=lambda q: q.t_ns)  # no list of an hour of times
        cands = [i for i in (j - 1, j) if 0 <= i < len(qs)]
        i = min(cands, key=lambda k: (abs(qs[k].t_ns - t), k))
        prev_t = qs[i - 1].t_ns if i > 0 and sc.detector.use_previous else None
        cams = [c for c in sc.detector.cameras if c in src.episode.topics]
        cur = src.frames_at(qs[i].t_ns, cams)
        prev = src.frames_at(prev_t, cams) if prev_t is not None else [None] * len(cams)
        return QueryView(
            i, sc.queries[i], prev_t, [(c, p, f) for c, p, f in zip(cams, prev, cur, strict=True)]
        )

    # -- edits
    def _refusal(self) -> Outcome | None:
        """Why no edit can be made now, or None."""
        entry, sc = self.entry, self.sidecar
        if entry is None or self.source is None:
            return Outcome("refused", "pick an episode first")
        if sc is None:
            if self.sidecar_error:
                return Outcome("refused", self.sidecar_error)
            return Outcome("refused", NO_SIDECAR.format(path=entry.key, task=self.catalog.task))
        return None

    def can_undo(self) -> bool:
        """Whether `undo` has an edit of this tab to undo on the sidecar shown."""
        with self.lock:
            entry, sc = self.entry, self.sidecar
            return (
                entry is not None
                and sc is not None
                and bool(self._undo.get(entry.key))
                and self._wrote.get(entry.key) == sc.content_sha256
            )

    def undo(self) -> Outcome:
        """Undo this tab's last saved edit of the episode shown, saved as a new revision."""
        with self.lock:
            refusal = self._refusal()
            if refusal is not None:
                return refusal
            entry, sc = self.entry, self.sidecar
            assert entry is not None and sc is not None
            steps = self._undo.get(entry.key, [])
            if steps and self._wrote.get(entry.key) != sc.content_sha256:
                self._forget(entry)  # the sidecar shown is not the one this tab wrote
                return Outcome(
                    "refused",
                    "nothing to undo: the sidecar was reloaded since this tab's last edit",
                )
            if not steps:
                return Outcome("refused", "nothing to undo: this tab has not edited this episode")
            before = steps[-1]
            out = self._save(entry, edits.undo(sc, before, self.clock()))
            if out.kind != "saved":
                return out
            steps.pop()
            assert self.sidecar is not None
            self._wrote[entry.key] = self.sidecar.content_sha256
            e = before.edit
            at = (e.t_ns - sc.episode.start_ns) / 1e9
            what = "the acceptance" if e.op == "accept" else f"{e.op} at {at:.2f} s"
            return Outcome("saved", f"undid {what}: {out.message}")

    def _forget(self, entry: Entry) -> None:
        self._undo.pop(entry.key, None)
        self._wrote.pop(entry.key, None)

    def edit(self, op: EditOp) -> Outcome:
        """Apply `op` at the slider time and save it compare-and-swap."""
        if op == "undo":
            return self.undo()
        with self.lock:
            refusal = self._refusal()
            if refusal is not None:
                return refusal
            entry, sc, src = self.entry, self.sidecar, self.source
            assert entry is not None and sc is not None and src is not None
            now, t = self.clock(), self.t_ns
            step_at = src.episode.step_at
            try:
                if op == "add":
                    new = edits.add_keyframe(sc, t, step_at, now)
                elif op == "delete":
                    new = edits.delete_keyframe(sc, t, now)
                elif op == "nudge_back":
                    new = edits.nudge_keyframe(sc, t, -1, step_at, now)
                elif op == "nudge_forward":
                    new = edits.nudge_keyframe(sc, t, 1, step_at, now)
                else:
                    new = edits.accept(sc, now)
            except edits.EditError as e:
                return Outcome("refused", str(e))
            out = self._save(entry, new)
            if out.kind == "saved" and self.sidecar is not None:
                steps = self._undo.setdefault(entry.key, [])
                if self._wrote.get(entry.key) != sc.content_sha256:
                    steps.clear()  # earlier steps were for a sidecar this tab no longer shows
                steps.append(edits.Before.of(sc, new))
                del steps[:-MAX_UNDO]
                self._wrote[entry.key] = self.sidecar.content_sha256
            return out

    def _save(self, entry: Entry, new: Sidecar) -> Outcome:
        bases = [self.catalog.out_dir] if self.catalog.out_dir else self.catalog.bases
        if entry.sidecar.exists() and not is_inside(entry.sidecar, bases):
            return Outcome(
                "refused", f"{entry.sidecar}: resolves outside the given folders; not written"
            )
        loaded = self.sidecar
        try:
            saved = save(entry.sidecar, new, loaded)
        except SidecarConflict:
            self._forget(entry)
            self.reload()
            was = None if loaded is None else (loaded.generation, loaded.review.revision)
            exists = self.sidecar is not None or bool(self.sidecar_error)
            reason = describe_change(was, self.sidecar, exists, since="this tab loaded it")
            return Outcome(
                "conflict",
                f"{entry.key}: {reason}; nothing was overwritten. Showing what is on disk "
                "now: redo your edit if it is still needed.",
            )
        except (BppError, OSError) as e:
            return Outcome("error", f"{entry.sidecar}: could not save ({e})")
        self.catalog.note_saved(entry, saved)
        self.sidecar, self.loaded_revision = saved, saved.review.revision
        return Outcome("saved", f"saved {entry.key} (revision {saved.review.revision})")
