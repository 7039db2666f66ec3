"""Helpers shared by the readers."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Generic, Protocol, TypeVar

from data_schemas.errors import EpisodeError


def normalize_msgtype(name: str) -> str:
    """ROS 2-style type name: `sensor_msgs/CompressedImage` -> `sensor_msgs/msg/CompressedImage`."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


class _Closable(Protocol):
    def close(self) -> None: ...


H = TypeVar("H", bound=_Closable)


class LazyHandle(Generic[H]):
    """The open file or database of a reader: opened by `open_` on first use, so a reader
    costs nothing until it is read, and closed by `close` (again on the next use)."""

    def __init__(self, open_: Callable[[], H]) -> None:
        self._open = open_
        self._handle: H | None = None

    def get(self) -> H:
        if self._handle is None:
            self._handle = self._open()
        return self._handle

    def close(self) -> None:
        if self._handle is not None:
            self._handle.close()
            self._handle = None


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


#: The first 16 bytes of every SQLite 3 database file.
SQLITE_MAGIC = b"SQLite format 3\0"


def check_sqlite_file(db: Path) -> None:
    """Raise `EpisodeError` unless `db` is a whole SQLite database (a ROS 2 bag's `.db3`).

    A cut SQLite file can still answer queries over the pages it kept, so the size its
    100-byte header declares (page size x page count) is compared with the size on disk; a
    git-LFS or git-annex placeholder is named as such.
    """
    with open(db, "rb") as f:
        head = f.read(100)
    if len(head) < 100 or not head.startswith(SQLITE_MAGIC):
        if (hint := placeholder(db)) is not None:
            raise hint
        raise EpisodeError(f"{db}: not an SQLite database; the bag is corrupt")
    page = int.from_bytes(head[16:18], "big")
    page = 65536 if page == 1 else page  # 1 encodes the largest page size
    pages = int.from_bytes(head[28:32], "big")
    valid = head[24:28] == head[92:96]  # the page count is trustworthy only then
    if valid and db.stat().st_size < page * pages:
        raise EpisodeError(
            f"{db}: truncated ({db.stat().st_size} of {page * pages} bytes); copy or record "
            "the bag again"
        )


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
