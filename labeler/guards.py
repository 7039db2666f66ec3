"""Checks that turn hostile or mistaken input into one line naming the fix, before anything
is paid for: flag values, the query rate against the camera, dangling episode links, OS
errors met while labeling, and why a VLM server cannot be reached.

Pure functions over their arguments (plus the file system or a socket where named); the CLI
and the engine call them at their edges.
"""

from __future__ import annotations

import argparse
import errno
import math
import os
import socket
from collections.abc import Sequence
from pathlib import Path
from urllib.parse import urlsplit

from data_schemas import sidecar as sc
from data_schemas.episode import Episode
from data_schemas.errors import EpisodeError
from labeler.vlm.base import RetryableError

#: A query rate may exceed the fastest selected camera's mean frame rate by this factor
#: (frame-time jitter); beyond it every query would repeat the previous one's frames.
RATE_SLACK = 1.25
#: Free space a sidecar's disk must have before an episode's requests are sent, bytes.
MIN_FREE_BYTES = 1 << 20


def os_error_line(path: Path, e: OSError) -> str:
    """One line for an OS error met while labeling `path`, with the fix where there is one.

    `e.filename` tells reading the episode (the episode itself) from writing its sidecar.
    """
    what = e.strerror or type(e).__name__
    other = e.filename is not None and os.fsdecode(e.filename) != str(path)
    where = f" ({os.fsdecode(e.filename)})" if other else ""
    elsewhere = "pass --out DIR to write sidecars elsewhere"
    hint = {
        errno.ENOSPC: f"the disk is full: free space (or {elsewhere})",
        errno.EDQUOT: f"over the disk quota: free space (or {elsewhere})",
        errno.EROFS: f"read-only file system: {elsewhere}",
        errno.EACCES: f"check its permissions (or {elsewhere})"
        if other
        else "check its permissions",
        errno.EPERM: f"check its permissions (or {elsewhere})"
        if other
        else "check its permissions",
    }.get(e.errno or 0)
    return f"{path}: {what}{where}" + (f"; {hint}" if hint else "")


def cannot_connect(e: RetryableError) -> bool:
    """A failure to connect at all (refused, unreachable, no route), not an HTTP error."""
    return e.status is None and "Connect" in str(e)


def check_rate(episode: Episode, cameras: Sequence[str], rate_hz: float) -> None:
    """Refuse a query rate the episode cannot use, before any query is planned.

    Above the fastest selected camera's frame rate (with `RATE_SLACK`) every query would
    repeat frames; a plan longer than a sidecar may hold (`sidecar.MAX_QUERIES`) could
    never be read back. Raises `EpisodeError` naming the rate to use.
    """
    if not 0 < rate_hz < math.inf:
        raise EpisodeError(f"{episode.path}: query rate {rate_hz!r} Hz; pass a positive --rate")
    fps = 0.0
    for c in cameras:
        t = episode.topics[c].times_ns
        if len(t) >= 2 and int(t[-1]) > int(t[0]):
            fps = max(fps, (len(t) - 1) / ((int(t[-1]) - int(t[0])) / 1e9))
    if fps > 0 and rate_hz > fps * RATE_SLACK:
        raise EpisodeError(
            f"{episode.path}: query rate {rate_hz:g} Hz is above the camera frame rate "
            f"(~{fps:.3g} Hz): queries would repeat frames; pass --rate {fps:.3g} or less"
        )
    n = (episode.end_ns - episode.start_ns) / 1e9 * rate_hz + 1
    if n > sc.MAX_QUERIES:
        raise EpisodeError(
            f"{episode.path}: {n:.0f} queries at {rate_hz:g} Hz, more than a sidecar holds "
            f"({sc.MAX_QUERIES}); pass a lower --rate"
        )


def finite(v: float | None) -> bool:
    return v is None or math.isfinite(v)


#: Suffixes of episode files; a symlink so named whose target is missing is reported.
EPISODE_SUFFIXES = (".mcap", ".bag", ".hdf5", ".db3")


def dangling_episode_links(root: Path) -> list[str]:
    """One line per symlink under `root` named like an episode whose target is missing (an
    un-fetched git-annex or DVC file): discovery cannot list it, and silence would read as
    "done"."""
    if not root.is_dir():
        return []
    out = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        for name in files + [d for d in dirs if d.endswith(EPISODE_SUFFIXES)]:
            p = Path(folder) / name
            if name.endswith(EPISODE_SUFFIXES) and p.is_symlink() and not p.exists():
                out.append(
                    f"{p}: a symlink to a missing file ({os.readlink(p)}); fetch it "
                    "(git annex get, dvc pull) or remove the link"
                )
    return out


def check_flags(args: argparse.Namespace) -> str | None:
    """The first flag value that cannot work, as a message naming the fix; None if all can.

    Checked before anything is read or sent, so a typo never costs a request.
    """
    for name, v in (("--concurrency", args.concurrency), ("--retries", args.retries + 1)):
        if v < 1:
            return f"{name} must be positive"
    if args.rate is not None and not (finite(args.rate) and args.rate > 0):
        return f"--rate {args.rate}: must be positive (queries per second)"
    if args.rpm is not None and not (finite(args.rpm) and args.rpm >= 1):
        return (
            f"--rpm {args.rpm}: must be at least 1 request per minute (leave it out for no "
            "limit; --rpd N caps requests per day)"
        )
    if not (finite(args.timeout) and args.timeout > 0):
        return f"--timeout {args.timeout}: must be positive (seconds)"
    if not (finite(args.poll_interval) and args.poll_interval > 0):
        return f"--poll-interval {args.poll_interval}: must be positive (seconds)"
    if args.max_image_side is not None and args.max_image_side < 16:
        return f"--max-image-side {args.max_image_side}: must be at least 16 pixels"
    for name, v in (("--stub-fpr", args.stub_fpr), ("--stub-fnr", args.stub_fnr)):
        if not (finite(v) and 0.0 <= v <= 1.0):
            return f"{name} {v}: must be a probability between 0 and 1"
    if not (finite(args.stub_latency) and args.stub_latency >= 0):
        return f"--stub-latency {args.stub_latency}: must be a non-negative number of seconds"
    if args.out is not None and not args.dry_run:
        folder = args.out
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            return f"--out {args.out}: {folder} is a file, not a folder; pass a folder"
        if not os.access(folder, os.W_OK | os.X_OK):
            return f"--out {args.out}: {folder} is read-only; pass a folder you can write"
    return None


def connect_cause(url: str | None) -> str | None:
    """Why a TCP connection to `url`'s host and port fails ("Connection refused"), or None."""
    if not url:
        return None
    try:
        parts = urlsplit(url)
        host = parts.hostname
        port = parts.port or (443 if parts.scheme == "https" else 80)
    except ValueError:
        return None
    if host is None:
        return None
    try:
        with socket.create_connection((host, port), timeout=3.0):
            return None
    except socket.gaierror as e:
        return f"{host}: cannot resolve the name ({e.strerror})"
    except OSError as e:
        return f"{host}:{port}: {e.strerror or type(e).__name__}"
