"""Helpers shared by the readers."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from data_schemas.errors import EpisodeError


def normalize_msgtype(name: str) -> str:
    """ROS 2-style type name: `sensor_msgs/CompressedImage` -> `sensor_msgs/msg/CompressedImage`."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


LFS_POINTER = b"version https://git-lfs.github.com/spec/v1"
ANNEX_MARK = b"/annex/objects/"


def placeholder(path: Path) -> EpisodeError | None:
    """The error for a file that only stands for the recording (a git-LFS pointer or a
    git-annex link left by a clone that did not fetch the data), else None."""
    try:
        with open(path, "rb") as f:
            head = f.read(200)
    except OSError:
        return None
    if head.startswith(LFS_POINTER):
        return EpisodeError(
            f"{path}: a git-LFS pointer, not the recording (the clone did not fetch it); run "
            "`git lfs pull` in its repository"
        )
    if ANNEX_MARK in head[:200] and len(head) < 200:
        return EpisodeError(
            f"{path}: a git-annex placeholder, not the recording; run `git annex get` on it"
        )
    return None


def unreadable(path: Path, err: BaseException) -> EpisodeError:
    """The one-line error for a container that fails to parse, whatever the library raised."""
    if path.is_file() and (hint := placeholder(path)) is not None:
        return hint
    detail = str(err).splitlines()[0][:160] if str(err) else ""
    kind = type(err).__name__
    return EpisodeError(
        f"{path}: unreadable ({kind}{': ' + detail if detail else ''}); the file "
        "is truncated or corrupt, copy or record it again"
    )


@contextlib.contextmanager
def translated_errors(path: Path) -> Iterator[None]:
    """Turn whatever a container library raises into the one-line `EpisodeError`.

    The mcap reader raises struct.error, ValueError (CRC) or UnicodeDecodeError on damaged
    files, rosbags raw sqlite errors, h5py OSError: callers see `EpisodeError` only.
    """
    try:
        yield
    except EpisodeError:
        raise
    except Exception as e:
        raise unreadable(path, e) from None
