"""Content hashes of episodes (a file, or every file of a ROS 2 bag folder)."""

from __future__ import annotations

import hashlib
from pathlib import Path

_BLOCK = 1 << 20


def episode_sha256(path: Path) -> str:
    """sha256 of an episode's bytes; for a folder, of each file's relative path and bytes in
    sorted order, so renaming or editing any file changes it."""
    if not path.exists():  # a virtual episode (one of a LeRobot dataset's): its reader hashes it
        from data_schemas.readers import content_sha256

        digest = content_sha256(path)
        if digest is not None:
            return digest
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if f != path:
            h.update(f.relative_to(path).as_posix().encode() + b"\0")
        with open(f, "rb") as fh:
            while block := fh.read(_BLOCK):
                h.update(block)
    return h.hexdigest()
