"""Atomic file writes, shared by sidecars, checkpoints, caches and reports."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def atomic_write(path: Path, data: bytes | memoryview) -> None:
    """Write `data` to `path` so a reader sees the old or the new file, never a part.

    Temp file `.<name>.<random>.tmp` in the same folder, fsync, `os.replace`, fsync of the
    folder. A writer killed mid-write leaves only such a temp file behind (callers that can
    tell a stale one prune it). `data` may be a memoryview of a large array (no copy).
    """
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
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
