"""Checks that turn hostile or mistaken input into one line naming the fix, before anything
is paid for: flag values, the query rate against the camera, dangling episode links, two
episodes sharing a sidecar, OS errors met while labeling, and why a VLM server cannot be
reached.

Pure functions over their arguments (plus the file system or a socket where named); the CLI
and the engine call them at their edges.
"""

from __future__ import annotations

import contextlib
import errno
import math
import os
import socket
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING
from urllib.parse import urlsplit

from data_schemas import sidecar as sc
from data_schemas.episode import Episode
from data_schemas.errors import EpisodeError
from data_schemas.files import nearest_existing, write_block
from labeler.vlm import batch_backends, capabilities
from labeler.vlm.base import RetryableError

if TYPE_CHECKING:
    from labeler.flags import LabelFlags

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


def check_writable(path: Path, out_path: Path, out_dir_given: bool) -> None:
    """Fail before any request when the sidecar's folder cannot be written: raises
    `EpisodeError` naming the fix (`out_dir_given`: the sidecars go under `--out`)."""
    folder = nearest_existing(out_path.parent)
    fix = "choose another --out" if out_dir_given else "pass --out DIR"
    if not folder.is_dir():
        raise EpisodeError(f"{path}: cannot write its sidecar: {folder} is not a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise EpisodeError(
            f"{path}: cannot write its sidecar: {folder} is read-only; {fix} to write "
            "sidecars elsewhere"
        )
    with contextlib.suppress(OSError):
        st = os.statvfs(folder)
        if st.f_bavail * st.f_frsize < MIN_FREE_BYTES:
            raise EpisodeError(
                f"{path}: cannot write its sidecar: the disk holding {folder} is full; "
                f"free space or {fix} on another disk"
            )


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


def shared_sidecars(
    items: Iterable[tuple[Path, Path]], task: str, out_dir: Path | None
) -> tuple[list[tuple[Path, Path]], list[str]]:
    """`items` (episode, root) less those whose sidecar path an earlier one already has,
    and one line for each left out, naming both episodes and the fix."""
    seen: dict[Path, Path] = {}
    kept: list[tuple[Path, Path]] = []
    errors: list[str] = []
    for ep, root in items:
        path = Path(os.path.abspath(sc.sidecar_path(ep, task, out_dir, root)))
        first = seen.get(path)
        if first is not None:
            errors.append(
                f"{ep}: its sidecar {path} would also be {first}'s (both are found under "
                "folders of the same name); label them in separate runs with different --out"
            )
            continue
        seen[path] = ep
        kept.append((ep, root))
    return kept, errors


def check_flags(f: LabelFlags) -> str | None:
    """The first flag value that cannot work, as a message naming the fix; None if all can.

    Checked before anything is read or sent, so a typo never costs a request.
    """
    for name, v in (("--concurrency", f.concurrency), ("--retries", f.retries + 1)):
        if v < 1:
            return f"{name} must be positive"
    if f.rate is not None and not (finite(f.rate) and f.rate > 0):
        return f"--rate {f.rate}: must be positive (queries per second)"
    if f.rpm is not None and not (finite(f.rpm) and f.rpm >= 1):
        return (
            f"--rpm {f.rpm}: must be at least 1 request per minute (leave it out for no "
            "limit; --rpd N caps requests per day)"
        )
    if f.out is not None and not f.dry_run:
        block = write_block(f.out)
        if block is not None and block.is_file:
            return f"--out {f.out}: {block.folder} is a file, not a folder; pass a folder"
        if block is not None:
            return f"--out {f.out}: {block.folder} is read-only; pass a folder you can write"
    return _cost_and_scale_flags(f)


def _cost_and_scale_flags(f: LabelFlags) -> str | None:
    """The cost flags' and the quota/batch flags' problem, if any."""
    for name, price in (("--price-in", f.price_in), ("--price-out", f.price_out)):
        if price is not None and not (finite(price) and price >= 0):
            return f"{name} {price}: must be a non-negative price in USD per million tokens"
    if f.batch and (f.media_resolution or f.reasoning_effort):
        # batch jobs build their own requests
        return (
            "--media-resolution and --reasoning-effort are not applied to --batch jobs yet; "
            "drop them or label without --batch"
        )
    if f.spread_days and f.rpd is None:
        return "--spread-days needs --rpd N"
    if f.rpd is not None and f.rpd < 1:
        return "--rpd must be positive"
    if f.batch and capabilities(f.vlm).batch is None:
        return "--batch needs " + " or ".join(f"--vlm {n}" for n in batch_backends())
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
