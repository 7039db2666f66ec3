"""Which code produced a run or an evaluation: the git commit and a digest of the sources.

The commit names the code for a reader; the digest (sha256 over the tracked Python sources of
the packages that compute results, path and bytes) is what decides whether a saved result
still matches this code, so a docs-only commit does not invalidate it and an uncommitted
edit does.
"""

from __future__ import annotations

import hashlib
import subprocess
from functools import cache
from pathlib import Path
from typing import Any

#: The repository (or installed site) root that holds the packages.
ROOT = Path(__file__).resolve().parents[2]
#: Packages whose code decides what a run or an evaluation computes.
PACKAGES = ("data_schemas", "labeler", "sim", "trainer")


def source_digest(root: Path = ROOT) -> str:
    """sha256 hex of every `*.py` under `PACKAGES` of `root` (sorted paths and bytes)."""
    h = hashlib.sha256()
    for pkg in PACKAGES:
        for path in sorted((root / pkg).rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0")
            h.update(path.read_bytes() + b"\0")
    return h.hexdigest()


def _git(*args: str) -> str | None:
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=30, check=True
        )
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout.strip()


@cache
def code_version() -> dict[str, Any]:
    """`{"commit": hex or None, "dirty": bool or None, "source_sha256": hex}` of this
    checkout (commit and dirty are None outside a git checkout, e.g. an installed wheel)."""
    commit = _git("rev-parse", "HEAD")
    status = _git("status", "--porcelain", "--untracked-files=no", "--", *PACKAGES)
    return {
        "commit": commit,
        "dirty": None if status is None else bool(status),
        "source_sha256": source_digest(),
    }
