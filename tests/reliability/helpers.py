"""Shared by the second-round reliability tests (rows 14-23): tiny episodes, fake-server
arguments and a small real file system (tmpfs) for disk-full and read-only faults."""

from __future__ import annotations

import contextlib
import os
import subprocess
import uuid
from collections.abc import Iterator
from pathlib import Path

import pytest

from data_schemas import sidecar as sc
from tests.episode_factory import EpisodeSpec, episode_path, write_episode

TASK = "drawer_search"
#: 3 s at 5 Hz: 4 queries per episode at the task's 1 Hz.
SPEC = EpisodeSpec(duration_s=3.0, camera_hz=5.0, state_hz=10.0, size=16)


def make_eps(root: Path, n: int, spec: EpisodeSpec = SPEC) -> list[Path]:
    """`n` episodes whose frames all differ (distinct seeds)."""
    return [
        write_episode(
            episode_path(root, f"ep{i:02d}", "mcap"),
            "mcap",
            EpisodeSpec(**{**spec.__dict__, "seed": i}),
        )
        for i in range(n)
    ]


def openai_args(url: str, cache: Path | None, *extra: str) -> list[str]:
    """`bpp-label` flags for the fake OpenAI-compatible server at `url`."""
    head = ["--task", TASK, "--vlm", "openai", "--model", "fake", "--base-url", url, "-q"]
    return head + (["--cache", str(cache)] if cache else ["--no-cache"]) + list(extra)


def answered(eps: list[Path], out: Path | None = None) -> int:
    """yes/no answers kept in the sidecars of `eps` (0 for an episode with none)."""
    n = 0
    for ep in eps:
        p = sc.sidecar_path(ep, TASK, out, ep.parent)
        if p.exists():
            n += sum(q.answer != "unknown" for q in sc.load(p).queries)
    return n


@contextlib.contextmanager
def tmpfs(size_kib: int, read_only: bool = False) -> Iterator[Path]:
    """A real small file system (needs root: mount tmpfs); skips the test where it cannot."""
    where = Path("/tmp") / f"bpp-tmpfs-{uuid.uuid4().hex[:8]}"
    where.mkdir()
    opts = f"size={size_kib}k" + (",ro" if read_only else "")
    r = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", opts, "tmpfs", str(where)], capture_output=True, timeout=10
    )
    if r.returncode != 0:
        where.rmdir()
        pytest.skip(f"cannot mount a tmpfs here ({r.stderr.decode().strip()[:80]})")
    try:
        yield where
    finally:
        subprocess.run(["umount", "-l", str(where)], capture_output=True, timeout=10)
        with contextlib.suppress(OSError):
            where.rmdir()


def remount_read_only(where: Path) -> None:
    subprocess.run(["mount", "-o", "remount,ro", str(where)], check=True, timeout=10)


def fill(where: Path) -> int:
    """Fill the file system holding `where` until it is full. Returns bytes written."""
    n = 0
    fd = os.open(where / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        for chunk in (b"\0" * 4096, b"\0"):
            with contextlib.suppress(OSError):
                while os.write(fd, chunk) == len(chunk):
                    n += len(chunk)
    finally:
        os.close(fd)
    return n
