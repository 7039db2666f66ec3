"""The fixed-width text table (data_schemas/text_table.py)."""

from __future__ import annotations

import pytest

from data_schemas.text_table import text_table


def test_columns_are_as_wide_as_their_widest_cell_names_left_numbers_right() -> None:
    assert text_table(("episode", "queries"), [("a.mcap", 12), ("day1/long_name.bag", 3)]) == (
        "episode             queries\n"
        "------------------  -------\n"
        "a.mcap                   12\n"
        "day1/long_name.bag        3"
    )


@pytest.mark.parametrize(("left", "row"), [(0, "   a  b"), (1, "a     b"), (2, "a     b")])
def test_left_says_how_many_leading_columns_are_left_aligned(left: int, row: str) -> None:
    assert text_table(("name", "n"), [("a", "b")], left=left).splitlines()[1:] == ["----  -", row]


def test_a_table_without_rows_is_its_header_and_rule() -> None:
    assert text_table(("way", "wall s"), []) == "way  wall s\n---  ------"


def test_a_row_of_the_wrong_length_is_an_error() -> None:
    with pytest.raises((IndexError, ValueError)):
        text_table(("a", "b"), [("1",)])
    with pytest.raises(ValueError):
        text_table(("a", "b"), [("1", "2", "3")])
