"""labeler/flags.py: the ranges declared on bpp-label's flags and their one-line errors."""

from __future__ import annotations

import math

import pytest

from data_schemas.cli_flags import range_problem
from labeler.flags import LabelFlags


@pytest.mark.parametrize(
    ("values", "error"),
    [
        ({"stub_fpr": 1.5}, "--stub-fpr 1.5: must be a probability between 0 and 1"),
        ({"stub_fnr": -0.1}, "--stub-fnr -0.1: must be a probability between 0 and 1"),
        ({"stub_fnr": math.nan}, "--stub-fnr nan: must be a probability between 0 and 1"),
        ({"stub_latency": -1.0}, "--stub-latency -1.0: must be a non-negative number of seconds"),
        (
            {"stub_latency": math.inf},
            "--stub-latency inf: must be a non-negative number of seconds",
        ),
        ({"timeout": 0.0}, "--timeout 0.0: must be positive (seconds)"),
        ({"poll_interval": math.inf}, "--poll-interval inf: must be positive (seconds)"),
        ({"max_image_side": 8}, "--max-image-side 8: must be at least 16 pixels"),
    ],
)
def test_an_out_of_range_label_flag_is_one_line_naming_it(
    values: dict[str, float], error: str
) -> None:
    assert range_problem(LabelFlags, LabelFlags(**values)) == error  # type: ignore[arg-type]


def test_the_defaults_and_the_range_ends_are_in_range() -> None:
    assert range_problem(LabelFlags, LabelFlags()) is None
    ends = LabelFlags(stub_fpr=0.0, stub_fnr=1.0, stub_latency=0.0, max_image_side=16)
    assert range_problem(LabelFlags, ends) is None
