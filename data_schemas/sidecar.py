"""Keyframe sidecar files: `<episode path>.<task>.keyframes.json`.

The schema (`bpp.keyframes/1`) is fixed by docs/design.md, Sidecars. Records are frozen
dataclasses; one function (`sidecar_from_obj`) validates foreign JSON and raises
`SidecarError` for anything off. Saves are atomic (temp file in the same folder, fsync,
`os.replace`) and compare-and-swap under an advisory lock on the identity of what the
writer loaded (the sha256 of the bytes it read, or the file's `generation` with its
`review.revision`), so a viewer save and a labeler write can race without losing either's
edit, and a sidecar deleted and labeled again meanwhile (a new file, revision 0 again) is
never mistaken for the one that was loaded. Backups of replaced reviews never reuse a name.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import fcntl
import hashlib
import json
import math
import os
import secrets
import stat
import tempfile
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, cast

from data_schemas.errors import SidecarConflict, SidecarError
from data_schemas.files import NotRegularFile, atomic_write, current_umask, read_regular
from data_schemas.placement import mirrored
from data_schemas.tasks import check_task_name

SCHEMA = "bpp.keyframes/1"
Answer = Literal["yes", "no", "unknown"]
Source = Literal["vlm", "human"]
ReviewStatus = Literal["unreviewed", "accepted", "edited"]
ANSWERS: tuple[Answer, ...] = ("yes", "no", "unknown")
SOURCES: tuple[Source, ...] = ("vlm", "human")
STATUSES: tuple[ReviewStatus, ...] = ("unreviewed", "accepted", "edited")
#: Bounds that keep a hostile file from exhausting memory or time in the viewer/trainer.
MAX_QUERIES = 1_000_000
MAX_KEYFRAMES = 10_000
MAX_HISTORY = 100_000
#: Longest `generation` accepted from a file (ours are 32 hex digits).
MAX_GENERATION = 128


@dataclass(frozen=True)
class EpisodeRef:
    """Which episode a sidecar describes. `sha256` is of the episode's bytes (see hashing)."""

    path: str
    sha256: str
    start_ns: int
    end_ns: int


@dataclass(frozen=True)
class TaskRef:
    name: str
    prompt_sha256: str


@dataclass(frozen=True)
class LabelerInfo:
    """The labeling backend's settings the queries were made with (the sidecar's `detector`
    object: the key keeps its name, the record says what it is).

    `params` holds backend options that change answers (stub fpr/fnr/seed, temperature);
    a re-run with other settings relabels instead of skipping.
    """

    backend: str
    model: str
    rate_hz: float
    cameras: tuple[str, ...]
    use_previous: bool = True
    params: tuple[tuple[str, str], ...] = ()
    #: The server the queries went to, `scheme://host[:port]` of `--base-url` (no path,
    #: user or query); None (and absent from the file) for the provider's own endpoint.
    #: It tells a model served on this machine from a remote one (the training latency).
    server: str | None = None


@dataclass(frozen=True)
class Query:
    """One VLM question at `t_ns` (ns, episode clock). `latency_ms` of the original request."""

    t_ns: int
    answer: Answer
    raw: str
    latency_ms: float
    cached: bool = False
    tokens: int = 0


@dataclass(frozen=True)
class Keyframe:
    """A keyframe at query time `t_ns`; `step` indexes the episode's step timeline."""

    t_ns: int
    step: int
    source: Source


@dataclass(frozen=True)
class Edit:
    """One entry of `review.history`: what a person did, at which revision, when (ISO 8601)."""

    op: str
    step: int
    t_ns: int
    time: str
    revision: int


@dataclass(frozen=True)
class Review:
    status: ReviewStatus = "unreviewed"
    revision: int = 0
    history: tuple[Edit, ...] = ()


@dataclass(frozen=True)
class Sidecar:
    """One sidecar file's content.

    `generation`: a random id given to each fresh labeling and kept by review saves, so a
    file deleted and labeled again is a new file even when its revision repeats ("" in
    sidecars written before the field existed; the next save gives them one).
    `content_sha256`: sha256 of the bytes this record was parsed from ("" when it was built
    in memory). Not part of the file and not compared: it is what a compare-and-swap
    `save` checks the file on disk against.
    """

    episode: EpisodeRef
    task: TaskRef
    detector: LabelerInfo
    queries: tuple[Query, ...]
    keyframes: tuple[Keyframe, ...]
    complete: bool
    review: Review = field(default_factory=Review)
    schema: str = SCHEMA
    generation: str = ""
    content_sha256: str = field(default="", compare=False, repr=False)

    @property
    def n_unknown(self) -> int:
        return sum(q.answer == "unknown" for q in self.queries)

    @property
    def human_reviewed(self) -> bool:
        return self.review.status != "unreviewed"


def new_generation() -> str:
    """A fresh `Sidecar.generation`: 128 random bits as 32 hex digits."""
    return secrets.token_hex(16)


def sidecar_path(
    episode_path: Path, task: str, out_dir: Path | None = None, root: Path | None = None
) -> Path:
    """Where the sidecar of `episode_path` for `task` lives.

    Next to the episode by default (for a bag folder `ep_7/`, `ep_7.<task>.keyframes.json`
    beside it). With `out_dir`, under it, mirroring the episode's path relative to the
    parent of `root`, the folder it was found under (`data_schemas.placement`).
    `task` must be a safe task name (`data_schemas.tasks.check_task_name`): it is part of
    the file name, never a path.
    """
    name = f"{episode_path.name}.{check_task_name(task)}.keyframes.json"
    if out_dir is None:
        return episode_path.parent / name
    return out_dir / mirrored(episode_path, root).parent / name


# ---------------------------------------------------------------- to and from JSON


def _flat(record: Any) -> dict[str, Any]:
    """The fields of a record whose values are all JSON scalars, in field order
    (`dataclasses.asdict` without its deep copy, which costs more than the JSON encoding
    for an hour of 1 Hz queries)."""
    return dict(vars(record))


def sidecar_to_obj(sc: Sidecar) -> dict[str, Any]:
    """The JSON object of a sidecar, keys in schema order (`generation` only when set)."""
    det = _flat(sc.detector)
    det["cameras"] = list(sc.detector.cameras)
    det["params"] = dict(sc.detector.params)
    if det["server"] is None:  # only when set: older files and readers never see it
        del det["server"]
    return {
        "schema": sc.schema,
        **({"generation": sc.generation} if sc.generation else {}),
        "episode": _flat(sc.episode),
        "task": _flat(sc.task),
        "detector": det,
        "queries": [_flat(q) for q in sc.queries],
        "keyframes": [_flat(k) for k in sc.keyframes],
        "complete": sc.complete,
        "review": {
            "status": sc.review.status,
            "revision": sc.review.revision,
            "history": [_flat(e) for e in sc.review.history],
        },
    }


def dumps(sc: Sidecar) -> str:
    """Canonical text of a sidecar: byte-identical for equal sidecars."""
    return json.dumps(sidecar_to_obj(sc), indent=1, allow_nan=False) + "\n"


def _reject_constant(name: str) -> float:
    raise ValueError(f"non-finite number {name}")


def loads(text: str | bytes, where: str = "<sidecar>") -> Sidecar:
    """Parse and validate sidecar text. Raises `SidecarError` naming `where`.

    The record's `content_sha256` is the sha256 of `text` (UTF-8 when given as str)."""
    data = text.encode("utf-8", "surrogatepass") if isinstance(text, str) else text
    try:
        obj = json.loads(text, parse_constant=_reject_constant)
    except (ValueError, RecursionError) as e:
        raise SidecarError(f"{where}: not valid JSON ({e}); delete it to relabel") from None
    sc = sidecar_from_obj(obj, where)
    return dataclasses.replace(sc, content_sha256=hashlib.sha256(data).hexdigest())


class _Check:
    """Field accessors that raise one SidecarError naming the file and field."""

    def __init__(self, where: str) -> None:
        self.where = where

    def fail(self, field_name: str, problem: str) -> SidecarError:
        return SidecarError(f"{self.where}: {field_name} {problem}; fix or delete the sidecar")

    def obj_(self, v: Any, name: str) -> dict[str, Any]:
        if not isinstance(v, dict):
            raise self.fail(name, "must be an object")
        return cast(dict[str, Any], v)

    def list_(self, v: Any, name: str, max_len: int) -> list[Any]:
        if not isinstance(v, list):
            raise self.fail(name, "must be a list")
        if len(v) > max_len:
            raise self.fail(name, f"has {len(v)} entries (limit {max_len})")
        return v

    def str_(self, d: dict[str, Any], key: str, where: str) -> str:
        v = d.get(key)
        if not isinstance(v, str):
            raise self.fail(f"{where}.{key}", "must be a string")
        return v

    def int_(self, d: dict[str, Any], key: str, where: str, lo: int = 0) -> int:
        v = d.get(key)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(f"{where}.{key}", "must be an integer")
        if v < lo or v > 2**63 - 1:
            raise self.fail(f"{where}.{key}", f"is out of range ({v})")
        return v

    def num_(self, d: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
        v = d.get(key, default)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise self.fail(f"{where}.{key}", "must be a finite number")
        if v < 0:
            raise self.fail(f"{where}.{key}", f"must not be negative ({v})")
        return float(v)

    def bool_(self, d: dict[str, Any], key: str, where: str, default: bool | None = None) -> bool:
        v = d.get(key, default)
        if not isinstance(v, bool):
            raise self.fail(f"{where}.{key}", "must be true or false")
        return v

    def choice_(self, d: dict[str, Any], key: str, where: str, options: tuple[str, ...]) -> Any:
        v = d.get(key)
        if v not in options:
            raise self.fail(f"{where}.{key}", f"must be one of {'|'.join(options)}, got {v!r}")
        return v


def sidecar_from_obj(obj: Any, where: str = "<sidecar>") -> Sidecar:
    """Validate a parsed JSON object against `bpp.keyframes/1`.

    Checks types, ranges, that query and keyframe times are strictly increasing and inside
    the episode, and that no keyframe repeats. Raises `SidecarError` and nothing else.
    """
    c = _Check(where)
    top = c.obj_(obj, "sidecar")
    if top.get("schema") != SCHEMA:
        raise c.fail("schema", f"must be {SCHEMA!r}, got {top.get('schema')!r}")
    generation = top.get("generation", "")
    if not isinstance(generation, str) or len(generation) > MAX_GENERATION:
        raise c.fail("generation", f"must be a string of at most {MAX_GENERATION} characters")
    ep = c.obj_(top.get("episode"), "episode")
    episode = EpisodeRef(
        path=c.str_(ep, "path", "episode"),
        sha256=c.str_(ep, "sha256", "episode"),
        start_ns=c.int_(ep, "start_ns", "episode"),
        end_ns=c.int_(ep, "end_ns", "episode"),
    )
    if episode.end_ns < episode.start_ns:
        raise c.fail("episode.end_ns", "is before episode.start_ns")
    tk = c.obj_(top.get("task"), "task")
    task = TaskRef(
        name=c.str_(tk, "name", "task"), prompt_sha256=c.str_(tk, "prompt_sha256", "task")
    )
    dt = c.obj_(top.get("detector"), "detector")
    cams = c.list_(dt.get("cameras"), "detector.cameras", 64)
    if not all(isinstance(x, str) for x in cams):
        raise c.fail("detector.cameras", "must be a list of strings")
    params = c.obj_(dt.get("params", {}), "detector.params")
    if not all(isinstance(v, str) for v in params.values()) or len(params) > 256:
        raise c.fail("detector.params", "must map names to strings")
    server = dt.get("server")
    if server is not None and not isinstance(server, str):
        raise c.fail("detector.server", "must be a string")
    rate = c.num_(dt, "rate_hz", "detector")
    if rate <= 0:
        raise c.fail("detector.rate_hz", "must be positive")
    detector = LabelerInfo(
        backend=c.str_(dt, "backend", "detector"),
        model=c.str_(dt, "model", "detector"),
        rate_hz=rate,
        cameras=tuple(cams),
        use_previous=c.bool_(dt, "use_previous", "detector", default=True),
        params=tuple(sorted(params.items())),
        server=server,
    )
    queries = tuple(
        _query(c, q, i) for i, q in enumerate(c.list_(top.get("queries"), "queries", MAX_QUERIES))
    )
    keyframes = tuple(
        _keyframe(c, k, i)
        for i, k in enumerate(c.list_(top.get("keyframes"), "keyframes", MAX_KEYFRAMES))
    )
    for name, times in (
        ("queries", [q.t_ns for q in queries]),
        ("keyframes", [k.t_ns for k in keyframes]),
    ):
        for i in range(1, len(times)):
            if times[i] <= times[i - 1]:
                raise c.fail(
                    f"{name}[{i}].t_ns", "must be strictly increasing (duplicate or out of order)"
                )
        for i, t in enumerate(times):
            if not episode.start_ns <= t <= episode.end_ns:
                raise c.fail(f"{name}[{i}].t_ns", "is outside the episode")
    rv = c.obj_(top.get("review", {}), "review")
    history = tuple(
        _edit(c, e, i)
        for i, e in enumerate(c.list_(rv.get("history", []), "review.history", MAX_HISTORY))
    )
    review = Review(
        status=c.choice_(rv, "status", "review", STATUSES),
        revision=c.int_(rv, "revision", "review"),
        history=history,
    )
    return Sidecar(
        episode=episode,
        task=task,
        detector=detector,
        queries=queries,
        keyframes=keyframes,
        complete=c.bool_(top, "complete", "sidecar"),
        review=review,
        schema=SCHEMA,
        generation=generation,
    )


def _query(c: _Check, v: Any, i: int) -> Query:
    d = c.obj_(v, f"queries[{i}]")
    w = f"queries[{i}]"
    return Query(
        t_ns=c.int_(d, "t_ns", w),
        answer=c.choice_(d, "answer", w, ANSWERS),
        raw=c.str_(d, "raw", w)[:10_000],
        latency_ms=c.num_(d, "latency_ms", w),
        cached=c.bool_(d, "cached", w, default=False),
        tokens=int(c.num_(d, "tokens", w, default=0)),
    )


def _keyframe(c: _Check, v: Any, i: int) -> Keyframe:
    d = c.obj_(v, f"keyframes[{i}]")
    w = f"keyframes[{i}]"
    return Keyframe(
        t_ns=c.int_(d, "t_ns", w),
        step=c.int_(d, "step", w),
        source=c.choice_(d, "source", w, SOURCES),
    )


def _edit(c: _Check, v: Any, i: int) -> Edit:
    d = c.obj_(v, f"review.history[{i}]")
    w = f"review.history[{i}]"
    return Edit(
        op=c.str_(d, "op", w),
        step=c.int_(d, "step", w, lo=-1),
        t_ns=c.int_(d, "t_ns", w),
        time=c.str_(d, "time", w),
        revision=c.int_(d, "revision", w),
    )


# ---------------------------------------------------------------- files


def load(path: Path) -> Sidecar:
    """Read and validate a sidecar file. Raises `SidecarError` (also for unreadable files).

    Only a regular file is read: a FIFO or device under a sidecar's name is refused at once
    (reading it would block forever).
    """
    return loads(read_bytes(path), str(path))


def read_bytes(path: Path) -> bytes:
    """The bytes of the sidecar file at `path`, as `load` reads them. Raises `SidecarError`
    for anything but a readable regular file (a missing one included)."""
    try:
        return read_regular(path)
    except NotRegularFile as e:
        raise SidecarError(f"{path}: {e.strerror}; remove it (a sidecar is a JSON file)") from None
    except OSError as e:
        raise SidecarError(f"{path}: cannot read ({e.strerror})") from None


def load_optional(path: Path) -> Sidecar | None:
    """`load`, or None when the file does not exist."""
    return load(path) if path.exists() else None


LOCK_NAME = ".bpp-sidecars.lock"


@contextlib.contextmanager
def locked(path: Path) -> Iterator[None]:
    """Hold the exclusive advisory lock of the folder holding the sidecar at `path`.

    One hidden lock file per folder (not one per sidecar) keeps episode folders tidy; writes
    are short, so the coarser lock costs nothing. The file is never deleted: deleting it
    would let two writers hold locks on different inodes. Stale temp files of this sidecar,
    left by a writer killed mid-write, are removed while the lock is held (no live writer
    can own them then).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    lock = path.parent / LOCK_NAME
    try:  # 0666 less the umask: teammates who may write the sidecars may take the lock
        fd = os.open(lock, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except PermissionError:  # made by someone else, not writable by us: flock needs no write
        fd = os.open(lock, os.O_RDONLY | os.O_CLOEXEC)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        for stale in path.parent.glob(f".{glob_escape(path.name)}.*.tmp"):
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()
        yield
    finally:
        os.close(fd)


def glob_escape(name: str) -> str:
    return "".join(f"[{c}]" if c in "*?[" else c for c in name)


#: What a compare-and-swap save expects on disk: the record the writer loaded (from `load`
#: or `loads`), only a revision number (checked with the `generation` of the record being
#: saved, which must come from the loaded one), or None for "no file".
Expected = Sidecar | int | None


def _disk_bytes(path: Path) -> bytes | None:
    """The bytes of the sidecar file at `path`, None when there is none. Anything that is
    not a readable regular file (a FIFO, a folder) reads as b"": never a valid sidecar."""
    try:
        return read_regular(path)
    except FileNotFoundError:
        return None
    except OSError:
        return b""


def _parsed(raw: bytes | None, path: Path) -> Sidecar | None:
    if not raw:
        return None
    try:
        return loads(raw, str(path))
    except SidecarError:
        return None


def _identity(expected: Expected, sc: Sidecar) -> tuple[str, int] | None:
    """(generation, revision) the writer loaded, None when it loaded no file."""
    if expected is None:
        return None
    if isinstance(expected, Sidecar):
        return expected.generation, expected.review.revision
    return sc.generation, expected


def describe_change(
    was: tuple[str, int] | None, now: Sidecar | None, exists: bool, since: str = "it was loaded"
) -> str:
    """What happened to a sidecar between a load and a save, in words.

    `was`: (generation, revision) that was loaded, None when there was no file; `now`: the
    sidecar on disk (None when there is none or it cannot be read); `exists`: whether a file
    is there now. `since` completes "... since <since>".
    """
    if not exists:
        return f"the sidecar was deleted on disk since {since}"
    if now is None:
        return f"the file on disk is not a readable sidecar any more (changed since {since})"
    if was is None:
        return f"the episode was labeled since {since} (revision {now.review.revision} now)"
    generation, revision = was
    if now.generation != generation:
        return (
            f"the episode was relabeled since {since} (a new labeling, revision "
            f"{now.review.revision}; the loaded one was at revision {revision})"
        )
    if now.review.revision != revision:
        return (
            f"the sidecar was saved again since {since} (revision {now.review.revision} now, "
            f"{revision} when loaded)"
        )
    return f"the sidecar was changed on disk since {since} (same revision, other content)"


def _write(path: Path, out: Sidecar) -> Sidecar:
    """Write `out` atomically; returns it with the `content_sha256` of the bytes written."""
    data = dumps(out).encode()
    atomic_write(path, data)
    return dataclasses.replace(out, content_sha256=hashlib.sha256(data).hexdigest())


def save(path: Path, sc: Sidecar, expected: Expected) -> Sidecar:
    """Compare-and-swap save. Returns the sidecar as written (revision bumped).

    `expected` says what the caller loaded: the record itself (best: the file must still
    hold exactly the bytes it was parsed from, so a file deleted and labeled again, or
    edited by hand, is never overwritten even when its revision is the same), its revision
    alone (the file must have that revision and the `generation` of `sc`), or None when it
    saw no file. Otherwise nothing is written and `SidecarConflict` is raised, saying what
    changed, with the revision on disk (None: no file, -1: not a readable sidecar).
    The written revision is the loaded one + 1 (0 for a new file), so revision counts
    successful writes after the first. The written generation is `sc.generation` (a new
    labeling sets a new one), else the loaded one, else (a new or pre-generation file) a new
    one.
    """
    with locked(path):
        raw = _disk_bytes(path)
        current: Sidecar | None = None
        if expected is None:
            ok = raw is None
        elif raw is None:
            ok = False
        elif isinstance(expected, Sidecar) and expected.content_sha256:
            ok = hashlib.sha256(raw).hexdigest() == expected.content_sha256
        else:
            current = _parsed(raw, path)
            was = _identity(expected, sc)
            ok = current is not None and (current.generation, current.review.revision) == was
        if not ok:
            current = current or _parsed(raw, path)
            reason = describe_change(_identity(expected, sc), current, raw is not None)
            raise SidecarConflict(
                f"{path}: {reason}; nothing was written",
                None if raw is None else -1 if current is None else current.review.revision,
            )
        was = _identity(expected, sc)
        new_rev = 0 if was is None else was[1] + 1
        review = dataclasses.replace(sc.review, revision=new_rev)
        generation = sc.generation or (was[0] if was else "") or new_generation()
        return _write(path, dataclasses.replace(sc, review=review, generation=generation))


def overwrite(path: Path, sc: Sidecar) -> Sidecar:
    """Save regardless of what is on disk (labeler `--force`, or replacing a corrupt file).

    The revision still increases past whatever valid revision was there.
    """
    with locked(path):
        prev = _parsed(_disk_bytes(path), path)
        new_rev = 0 if prev is None else prev.review.revision + 1
        review = dataclasses.replace(sc.review, revision=new_rev)
        generation = sc.generation or new_generation()
        return _write(path, dataclasses.replace(sc, review=review, generation=generation))


#: Later backups of one revision: `<sidecar>.rev<N>.copy<k>.bak`, k = 2, 3, ... up to this.
MAX_BACKUP_COPIES = 100_000


def backup_path(path: Path, revision: int | None, copy: int = 1) -> Path:
    """Where a forced relabel keeps the file it replaced: beside it, named by revision
    (`<sidecar>.rev<N>.bak`, `<sidecar>.unreadable.bak` for a file that was not a sidecar).
    `copy` k > 1 names the k-th backup of that revision (`<sidecar>.rev<N>.copy<k>.bak`):
    a sidecar deleted and labeled again counts revisions from 0 again, and a name is never
    reused (`overwrite_with` takes the first free one)."""
    tag = f"rev{revision}" if revision is not None else "unreadable"
    more = f".copy{copy}" if copy > 1 else ""
    return path.with_name(f"{path.name}.{tag}{more}.bak")


def _claim(tmp: str, dest: Path, raw: bytes, mode: int) -> None:
    """Give the finished temp file `tmp` the name `dest` unless it is taken.

    A hard link never replaces a file and makes the name appear complete or not at all;
    where links are not supported, an exclusive create and write does the same (not
    atomic, but still never replacing). Raises `FileExistsError` when `dest` is taken.
    """
    try:
        os.link(tmp, dest)
        return
    except FileExistsError:
        raise
    except OSError:
        pass
    fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_CLOEXEC, mode)
    with os.fdopen(fd, "wb") as f:
        f.write(raw)
        f.flush()
        os.fsync(f.fileno())


def _keep_backup(path: Path, raw: bytes, revision: int | None) -> Path:
    """Copy `raw` (the file being replaced at `path`) to the first free `backup_path`,
    with that file's mode and (where allowed) group; never replaces an existing file."""
    try:
        old = os.stat(path)
        mode, gid = stat.S_IMODE(old.st_mode), old.st_gid
    except OSError:
        mode, gid = 0o666 & ~current_umask(), -1
    # Named like this sidecar's own temp files, so `locked` prunes it if we are killed.
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(f.fileno(), mode)
            if gid != -1 and gid != os.fstat(f.fileno()).st_gid:
                with contextlib.suppress(OSError):
                    os.fchown(f.fileno(), -1, gid)
            f.write(raw)
            f.flush()
            os.fsync(f.fileno())
        for copy in range(1, MAX_BACKUP_COPIES + 1):
            dest = backup_path(path, revision, copy)
            try:
                _claim(tmp, dest, raw, mode)
            except FileExistsError:
                continue
            break
        else:
            raise OSError(
                errno.EEXIST,
                f"{MAX_BACKUP_COPIES} backups of this revision already; remove old ones",
                str(backup_path(path, revision)),
            )
    finally:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)
    return dest


@dataclass(frozen=True)
class Overwritten:
    """What `overwrite_with` wrote, and where the replaced file was kept (None: not kept)."""

    sidecar: Sidecar
    backup: Path | None
    replaced_review: bool


def overwrite_with(path: Path, build: Callable[[Sidecar | None], Sidecar]) -> Overwritten:
    """`overwrite`, but built from what is on disk under the lock (labeler `--force`).

    `build` gets the sidecar on disk now (None when missing or corrupt), so a save made
    since the caller last read the file is seen, not silently replaced. A human-reviewed or
    unreadable file is first copied beside it under a name no earlier backup has
    (`backup_path`, same mode), so no review is lost to a forced relabel, however many
    times the sidecar is deleted, labeled and reviewed again; a vlm-only sidecar is simply
    replaced.
    """
    with locked(path):
        raw: bytes | None
        try:
            raw = read_regular(path)
        except FileNotFoundError:
            raw = None
        except OSError:  # a FIFO or unreadable file: replace it; nothing of ours to keep
            raw = None
        current: Sidecar | None = None
        broken = False
        if raw is not None:
            try:
                current = loads(raw, str(path))
            except SidecarError:
                broken = True
        backup = None
        if raw is not None and (broken or (current is not None and current.human_reviewed)):
            backup = _keep_backup(path, raw, None if current is None else current.review.revision)
        out = build(current)
        new_rev = 0 if current is None else current.review.revision + 1
        review = dataclasses.replace(out.review, revision=new_rev)
        generation = out.generation or new_generation()
        written = _write(path, dataclasses.replace(out, review=review, generation=generation))
        return Overwritten(written, backup, current is not None and current.human_reviewed)


class EpisodeLeases:
    """Per-episode leases, so two labeling runs on one folder never pay for one episode twice.

    A lease is a POSIX record lock on one byte of a hidden per-folder file
    (`.bpp-leases.lock`), at an offset taken from the sidecar's name: one file per folder
    however many episodes, released by the kernel when the process dies (no stale leases).
    Record locks belong to the process, so this object keeps each folder's file open until
    `close` (closing any descriptor of the file would drop every lease on it).
    """

    NAME = ".bpp-leases.lock"

    def __init__(self) -> None:
        self._fds: dict[Path, int] = {}
        self._held: set[Path] = set()

    @staticmethod
    def _offset(sidecar: Path) -> int:
        return int.from_bytes(hashlib.sha256(os.fsencode(sidecar.name)).digest()[:7], "big")

    def _fd(self, folder: Path) -> int | None:
        """The folder's lease file, or None where leases cannot be taken (a lease file this
        user may not write, a file system without record locks): labeling goes on unleased,
        as before leases existed, rather than failing."""
        if folder not in self._fds:
            folder.mkdir(parents=True, exist_ok=True)
            try:
                fd = os.open(folder / self.NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            except PermissionError:
                return None
            self._fds[folder] = fd
        return self._fds[folder]

    def try_acquire(self, sidecar: Path) -> bool:
        """Take the lease of the episode whose sidecar is `sidecar`; False if another run has it."""
        if sidecar in self._held:
            return True
        fd = self._fd(sidecar.parent)
        if fd is None:
            return True
        try:
            fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB, 1, self._offset(sidecar))
        except OSError as e:
            if e.errno in (errno.EAGAIN, errno.EACCES):
                return False
            if e.errno in (errno.ENOLCK, errno.EOPNOTSUPP, errno.EINVAL, errno.EBADF):
                return True  # no record locks here: go on unleased
            raise
        self._held.add(sidecar)
        return True

    def release(self, sidecar: Path) -> None:
        if sidecar in self._held:
            self._held.discard(sidecar)
            fd = self._fds[sidecar.parent]
            with contextlib.suppress(OSError):
                fcntl.lockf(fd, fcntl.LOCK_UN, 1, self._offset(sidecar))

    def close(self) -> None:
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()
        self._held.clear()
