"""Reliability figures: each test records the numbers behind its pass criterion.

`scripts/reliability_report.py` runs this suite with BPP_RELIABILITY_FIGURES=FILE (and
BPP_RELIABILITY_DENSE=1 for the full sweeps) and renders the recorded lines into
docs/reliability.md. In a plain test run the figures are only checked, not written.
"""

from __future__ import annotations

import fcntl
import json
import os
from collections.abc import Callable

import pytest

#: Full sweeps (every offset, more rounds) instead of the sampled CI versions.
DENSE = os.environ.get("BPP_RELIABILITY_DENSE") == "1"


@pytest.fixture
def record_figure(request: pytest.FixtureRequest) -> Callable[..., None]:
    """record_figure(row, case, figure, passed=True): one line of docs/reliability.md."""
    path = os.environ.get("BPP_RELIABILITY_FIGURES")

    def record(row: int, case: str, figure: str, passed: bool = True) -> None:
        if not path:
            return
        line = json.dumps(
            {
                "row": row,
                "case": case,
                "figure": figure,
                "passed": passed,
                "test": request.node.nodeid,
            }
        )
        with open(path, "a") as f:  # several xdist workers append to one file
            fcntl.flock(f, fcntl.LOCK_EX)
            f.write(line + "\n")

    return record
