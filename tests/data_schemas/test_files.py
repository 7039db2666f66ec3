"""data_schemas/files.py: the write check before long work and the JSON reader."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from data_schemas.files import WriteBlock, nearest_existing, read_json, write_block


def test_a_folder_to_be_made_is_checked_at_its_nearest_existing_ancestor(tmp_path: Path) -> None:
    assert nearest_existing(tmp_path / "a" / "b") == tmp_path
    assert write_block(tmp_path / "a" / "b") is None


def test_a_file_in_the_way_blocks_the_write(tmp_path: Path) -> None:
    (tmp_path / "f").write_text("x")
    assert write_block(tmp_path / "f" / "sub") == WriteBlock(tmp_path / "f", is_file=True)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes in read-only folders")
def test_a_read_only_folder_blocks_the_write(tmp_path: Path) -> None:
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        assert write_block(ro / "new") == WriteBlock(ro, is_file=False)
    finally:
        ro.chmod(0o755)


def test_read_json_words_a_missing_and_an_unreadable_file_as_told(tmp_path: Path) -> None:
    path = tmp_path / "doc.json"

    def read() -> object:
        return read_json(path, ValueError, missing="none here", unreadable=lambda e: f"bad: {e}")

    with pytest.raises(ValueError, match=r"^none here$"):
        read()
    path.write_text("{not json")
    with pytest.raises(ValueError, match=r"^bad: Expecting property name"):
        read()
    path.write_text('{"a": 1}')
    assert read() == {"a": 1}
