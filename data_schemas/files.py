"""File primitives shared by sidecars, checkpoints, caches and reports.

`atomic_write` replaces a file so readers see the old or the new bytes, never a part; a new
file gets the mode the umask allows (as `open()` would make it) and a replaced one keeps its
mode and group, so an admin's `chmod 664`/`chgrp team` survives every rewrite.
`read_regular` reads only regular files: a FIFO or device named like one of our files is
refused at once instead of blocking the reader forever.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

_umask_lock = threading.Lock()


class NotRegularFile(OSError):
    """The path exists but is not a regular file (a FIFO, socket, device or folder)."""


def current_umask() -> int:
    """The process umask (read from /proc where it can be, without changing it)."""
    with contextlib.suppress(OSError, ValueError):
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    with _umask_lock:  # fallback: os.umask can only be read by setting it
        mask = os.umask(0o022)
        os.umask(mask)
    return mask


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISDIR, "a folder"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def read_regular(path: Path, limit: int | None = None) -> bytes:
    """The bytes of the regular file at `path` (symlinks followed).

    Opens non-blocking and checks the opened file, so a FIFO never blocks the caller and
    the file checked is the file read. Raises `NotRegularFile` for anything but a regular
    file, `OSError` otherwise; with `limit`, reads at most `limit` bytes.
    """
    fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise NotRegularFile(0, f"{_kind(st.st_mode)}, not a regular file", str(path))
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read() if limit is None else f.read(limit)
    finally:
        os.close(fd)


def atomic_write(path: Path, data: bytes | memoryview) -> None:
    """Write `data` to `path` so a reader sees the old or the new file, never a part.

    Temp file `.<name>.<random>.tmp` in the same folder, fsync, `os.replace`, fsync of the
    folder. A new file gets mode 0666 less the umask; a replaced regular file keeps its mode
    and (where this process may set it) its group. A writer killed mid-write leaves only
    such a temp file behind (callers that can tell a stale one prune it). `data` may be a
    memoryview of a large array (no copy).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        old = os.stat(path)
    except OSError:
        old = None
    if old is not None and not stat.S_ISREG(old.st_mode):
        old = None
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if old is None:
                os.fchmod(f.fileno(), 0o666 & ~current_umask())
            else:
                if old.st_gid != os.fstat(f.fileno()).st_gid:
                    with contextlib.suppress(OSError):  # only a member of the group may
                        os.fchown(f.fileno(), -1, old.st_gid)
                os.fchmod(f.fileno(), stat.S_IMODE(old.st_mode))
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def nearest_existing(path: Path) -> Path:
    """`path` if it exists, else its nearest existing ancestor (where making it would start)."""
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


@dataclass(frozen=True)
class WriteBlock:
    """Why a folder cannot be written in: `folder` is its nearest existing ancestor (or the
    folder itself), which is a file (`is_file`) or is read-only for this process."""

    folder: Path
    is_file: bool


def write_block(folder: Path) -> WriteBlock | None:
    """What stops this process making files in `folder` (which need not exist yet: the
    folders a write would create are made under its nearest existing ancestor), else None.
    Checked before long work, so a run is never done only to find its output cannot be
    saved; the caller words the error with its flag and fix."""
    folder = nearest_existing(folder)
    if not folder.is_dir():
        return WriteBlock(folder, is_file=True)
    if not os.access(folder, os.W_OK | os.X_OK):
        return WriteBlock(folder, is_file=False)
    return None


def read_json(
    path: Path,
    error: Callable[[str], Exception],
    *,
    missing: str,
    unreadable: Callable[[Exception], str],
) -> Any:
    """The JSON document at `path`. A missing file raises `error(missing)`; one that cannot
    be read or parsed raises `error(unreadable(cause))`; both without the traceback chain,
    since the message already names the file and the fix. The shape is the caller's to
    check."""
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise error(missing) from None
    except (OSError, ValueError) as e:
        raise error(unreadable(e)) from None
