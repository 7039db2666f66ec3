"""The episodes the review app may show, their sidecars and review status.

Only paths found by discovery under the folders given on the command line are ever
opened. Clients name episodes by an opaque key that is looked up in a dict; a key is never
turned into a path. Episodes and sidecars whose real path (symlinks resolved) leaves the
given folders are skipped and never opened.

One catalog serves every tab. It remembers each sidecar's review status with the file's
stat signature (device, inode, size, mtime, ctime) taken before the read, so listing the
episodes costs one `stat` per episode and re-reads only sidecars that changed on disk: an
edit re-reads one file, not every file once per tab, and when that file holds exactly the
bytes the edit saved (`note_saved`, checked by sha256) it is not even parsed again.
"""

from __future__ import annotations

import hashlib
import logging
import os
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from data_schemas.errors import BppError, SidecarError
from data_schemas.readers import discover_items
from data_schemas.sidecar import Sidecar, load, loads, read_bytes, sidecar_path

log = logging.getLogger(__name__)

Status = Literal["unlabeled", "unreviewed", "edited", "accepted", "invalid"]
#: A client-sent key longer than this is not even looked up.
MAX_KEY_LEN = 4096
#: (st_dev, st_ino, st_size, st_mtime_ns, st_ctime_ns) of a sidecar; None when there is none.
Signature = tuple[int, int, int, int, int] | None


class CatalogError(BppError):
    """A path given on the command line cannot be reviewed."""


@dataclass(frozen=True)
class Entry:
    """One reviewable episode.

    `key`: its display path relative to the folder it was found in (unique in the catalog).
    `path`: the episode's real path; `sidecar`: where its sidecar lives (may not exist).
    """

    key: str
    path: Path
    sidecar: Path


@dataclass(frozen=True)
class EntryState:
    """Review state of an entry's sidecar as found on disk."""

    status: Status
    n_keyframes: int = 0
    revision: int | None = None
    complete: bool = False
    error: str = ""


def _signature(path: Path) -> Signature:
    """What changes when a sidecar is written: an atomic replace gives a new inode, and
    size and times change with the bytes. None when there is no file (or it cannot be
    stat'ed, which reading would not get past either)."""
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def _state_of(sc: Sidecar | None) -> EntryState:
    if sc is None:
        return EntryState("unlabeled")
    return EntryState(sc.review.status, len(sc.keyframes), sc.review.revision, sc.complete)


def is_inside(path: Path, bases: Sequence[Path]) -> bool:
    """True when `path`, with every symlink resolved, lies in one of `bases` (resolved)."""
    try:
        real = Path(os.path.realpath(path))
    except (OSError, ValueError):
        return False
    return any(real == b or real.is_relative_to(b) for b in bases)


class Catalog:
    """Episodes found under `roots`, with sidecars for `task` (beside them or under `out_dir`)."""

    def __init__(self, roots: Sequence[Path], task: str, out_dir: Path | None = None) -> None:
        self.task = task
        self.out_dir = Path(os.path.realpath(out_dir)) if out_dir is not None else None
        self.bases: list[Path] = []
        self.entries: list[Entry] = []
        self.skipped: list[str] = []
        self._by_key: dict[str, Entry] = {}
        #: entry key -> (signature before the last read, the state that read found)
        self._states: dict[str, tuple[Signature, EntryState]] = {}
        #: entry key -> (sha256 of the bytes a session saved, the state they hold)
        self._saved: dict[str, tuple[str, EntryState]] = {}
        self._states_lock = threading.Lock()
        #: one scan at a time: tabs listing at once wait for it and then share its reads
        self._scan_lock = threading.RLock()
        for root in roots:
            self._add_root(root)
        if not self.entries:
            raise CatalogError(
                "; ".join(self.skipped)
                or f"{', '.join(map(str, roots))}: no episodes found (expected *.mcap, *.bag or "
                "ROS 2 bag folders); pass the folder that holds them"
            )

    def _add_root(self, root: Path) -> None:
        real_root = Path(os.path.realpath(root))
        base = (
            real_root
            if real_root.is_dir() and not (real_root / "metadata.yaml").exists()
            else real_root.parent
        )
        self.bases.append(base)
        found = discover_items([real_root])
        for msg in found.problems:  # one line per folder that is not a dataset; go on
            self.skipped.append(msg)
            log.warning("%s", msg)
        for ep, _ in found.episodes:
            self._add_episode(ep, base, real_root)

    def _add_episode(self, ep: Path, base: Path, root: Path) -> None:
        if not is_inside(ep, [base]):
            self.skipped.append(f"{ep}: resolves outside {base}; skipped")
            log.warning("%s", self.skipped[-1])
            return
        if ep.is_dir():  # a ROS 2 bag folder: each of its files must stay inside too
            escaping = next((f for f in ep.rglob("*") if not is_inside(f, [base])), None)
            if escaping is not None:
                self.skipped.append(f"{ep}: {escaping.name} resolves outside {base}; skipped")
                log.warning("%s", self.skipped[-1])
                return
        real = Path(os.path.realpath(ep))
        sc = sidecar_path(ep, self.task, self.out_dir, root if root.is_dir() else root.parent)
        sc_base = [self.out_dir] if self.out_dir is not None else [base]
        # The sidecar may not exist yet: check the folder it would be written to.
        if not is_inside(sc.parent, sc_base) or (sc.exists() and not is_inside(sc, sc_base)):
            self.skipped.append(f"{sc}: sidecar resolves outside {sc_base[0]}; skipped")
            log.warning("%s", self.skipped[-1])
            return
        key = ep.relative_to(base).as_posix() if ep.is_relative_to(base) else ep.name
        if key in self._by_key:
            key = f"{len(self.bases)}:{key}"
        entry = Entry(key=key, path=real, sidecar=sc)
        self.entries.append(entry)
        self._by_key[key] = entry

    # -- lookups from client input
    def lookup(self, key: object) -> Entry | None:
        """The entry named by a client-sent `key`, or None. Never builds a path from it."""
        if not isinstance(key, str) or len(key) > MAX_KEY_LEN:
            return None
        return self._by_key.get(key)

    def index_of(self, entry: Entry) -> int:
        return self.entries.index(entry)

    # -- sidecars
    def _check_inside(self, entry: Entry) -> None:
        bases = [self.out_dir] if self.out_dir is not None else self.bases
        if not is_inside(entry.sidecar, bases):
            raise SidecarError(f"{entry.sidecar}: resolves outside the given folders; not read")

    def read_sidecar(self, entry: Entry) -> Sidecar | None:
        """The entry's sidecar read from disk now, or None when there is none. Raises
        `SidecarError`. What it finds also becomes the entry's remembered state."""
        sig = _signature(entry.sidecar)  # before the read: a later write changes it
        try:
            sc = None
            if entry.sidecar.exists():
                self._check_inside(entry)
                sc = load(entry.sidecar)
        except SidecarError as e:
            self._remember(entry, sig, EntryState("invalid", error=str(e)))
            raise
        self._remember(entry, sig, _state_of(sc))
        return sc

    def _remember(self, entry: Entry, sig: Signature, state: EntryState) -> None:
        with self._states_lock:
            self._states[entry.key] = (sig, state)

    def note_saved(self, entry: Entry, saved: Sidecar) -> None:
        """A session wrote `saved` (with its `content_sha256`) to the entry's sidecar: the
        next `state` reads the file again (whatever its stat signature says) but takes the
        state from `saved` when the file still holds exactly those bytes."""
        with self._states_lock:
            self._states.pop(entry.key, None)
            if saved.content_sha256:
                self._saved[entry.key] = (saved.content_sha256, _state_of(saved))

    def _read_state(self, entry: Entry) -> EntryState:
        sig = _signature(entry.sidecar)  # before the read, as in `read_sidecar`
        try:
            if not entry.sidecar.exists():
                state = EntryState("unlabeled")
            else:
                self._check_inside(entry)
                raw = read_bytes(entry.sidecar)
                with self._states_lock:
                    saved = self._saved.get(entry.key)
                if saved is not None and saved[0] == hashlib.sha256(raw).hexdigest():
                    state = saved[1]
                else:
                    state = _state_of(loads(raw, str(entry.sidecar)))
        except SidecarError as e:
            state = EntryState("invalid", error=str(e))
        self._remember(entry, sig, state)
        return state

    def state(self, entry: Entry) -> EntryState:
        """The entry's review state: remembered while the sidecar's stat signature is
        unchanged, read again when it changed."""
        with self._scan_lock:
            sig = _signature(entry.sidecar)
            with self._states_lock:
                known = self._states.get(entry.key)
            if known is not None and known[0] == sig:
                return known[1]
            return self._read_state(entry)

    def labels(self) -> list[str]:
        """Dropdown text of every entry, in catalog order (see `label`)."""
        with self._scan_lock:
            return [self.label(e) for e in self.entries]

    def label(self, entry: Entry, state: EntryState | None = None) -> str:
        """Dropdown text: `key · status · N kf`."""
        st = state or self.state(entry)
        if st.status in ("unlabeled", "invalid"):
            return f"{entry.key} · {st.status}"
        return f"{entry.key} · {st.status} · {st.n_keyframes} kf"

    def next_unreviewed(self, after: Entry | None = None) -> Entry | None:
        """The first labeled, unreviewed entry after `after` in catalog order (wrapping)."""
        start = 0 if after is None else self.index_of(after) + 1
        n = len(self.entries)
        with self._scan_lock:
            for i in range(n):
                entry = self.entries[(start + i) % n]
                if entry is after:
                    continue
                if self.state(entry).status == "unreviewed":
                    return entry
        return None
