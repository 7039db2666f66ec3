"""Helpers shared by the readers (data_schemas/readers/common.py): the SQLite file check of
ROS 2 bags and the lazily opened handle."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from data_schemas.errors import EpisodeError
from data_schemas.readers.common import LFS_POINTER, LazyHandle, check_sqlite_file


def _database(path: Path, rows: int = 200) -> Path:
    db = sqlite3.connect(path)
    db.execute("CREATE TABLE messages (id INTEGER PRIMARY KEY, data BLOB)")
    db.executemany("INSERT INTO messages (data) VALUES (?)", [(b"x" * 500,)] * rows)
    db.commit()
    db.close()
    return path


def test_a_whole_database_passes(tmp_path: Path) -> None:
    check_sqlite_file(_database(tmp_path / "bag_0.db3"))


def test_a_cut_database_is_truncated_with_the_sizes(tmp_path: Path) -> None:
    db = _database(tmp_path / "bag_0.db3")
    size = db.stat().st_size
    with open(db, "r+b") as f:
        f.truncate(size - 4096)
    with pytest.raises(EpisodeError, match=rf"truncated \({size - 4096} of {size} bytes\)"):
        check_sqlite_file(db)


@pytest.mark.parametrize(
    ("body", "says"),
    [
        (b"not a database at all" * 10, "not an SQLite database; the bag is corrupt"),
        (b"SQLite format 3\0", "not an SQLite database"),  # a header cut short
        (LFS_POINTER + b"\noid sha256:" + b"0" * 64 + b"\nsize 1\n", "git lfs pull"),
    ],
)
def test_other_files_are_named_with_what_they_are(tmp_path: Path, body: bytes, says: str) -> None:
    db = tmp_path / "bag_0.db3"
    db.write_bytes(body)
    with pytest.raises(EpisodeError, match=says):
        check_sqlite_file(db)


def test_a_lazy_handle_opens_on_first_use_and_again_after_close() -> None:
    opened: list[object] = []

    class Handle:
        closed = False

        def close(self) -> None:
            self.closed = True

    def open_() -> Handle:
        opened.append(Handle())
        return opened[-1]  # type: ignore[return-value]

    lazy = LazyHandle(open_)
    assert opened == []
    first = lazy.get()
    assert lazy.get() is first and len(opened) == 1
    lazy.close()
    lazy.close()  # a second close does nothing
    assert first.closed and lazy.get() is not first and len(opened) == 2
