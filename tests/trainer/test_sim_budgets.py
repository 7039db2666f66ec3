"""benchmarks/sim_budgets.py: every budget names runs that exist, and no edit changes a run's
key unnoticed (a changed key makes sim_table set the run aside and train it again: hours).

The keys are pinned as sha256 digests in resources/sim_table_keys.json, with the task and
the source digest held fixed. After an edit that is meant to change runs (a preset's values,
a budget's training flags), regenerate the file and say so in the commit:

    python -m tests.trainer.test_sim_budgets
"""

from __future__ import annotations

import hashlib
import json
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from tests.support.benchmarks import load_benchmark

KEYS = Path(__file__).parent / "resources" / "sim_table_keys.json"


def _digests(st: ModuleType, work: Path) -> dict[str, str]:
    """sha256 of `trained_with` for every (budget, run it names), the task and source digest
    fixed; frozen runs left out (their key holds the record of another run's folder)."""
    out: dict[str, str] = {}
    specs = {s.name: s for s in st.RUNS}
    for name, b in sorted(st.BUDGETS.items()):
        for run in b.runs or st.STANDARD:
            spec = specs[run]
            if spec.frozen_from:
                continue
            key: dict[str, Any] = st.trained_with(spec, b, work, "TASK", st._target_steps(spec, b))
            text = json.dumps(key, sort_keys=True)
            out[f"{name}/{run}"] = hashlib.sha256(text.encode()).hexdigest()
    return out


@pytest.fixture
def st(monkeypatch: pytest.MonkeyPatch) -> ModuleType:
    mod = load_benchmark("sim_table")
    import trainer.core.provenance as prov

    monkeypatch.setattr(prov, "code_version", lambda: {"commit": None, "source_sha256": "CODE"})
    return mod


def test_every_budget_names_runs_that_exist(st: ModuleType) -> None:
    names = {s.name for s in st.RUNS}
    assert len(names) == len(st.RUNS)  # no two runs share a name (a key per name)
    for budget, b in st.BUDGETS.items():
        missing = [r for r in (b.runs or st.STANDARD) if r not in names]
        assert not missing, f"budget {budget} names unknown runs {missing}"


def test_every_table_a_budget_has_rows_the_rule_reads(st: ModuleType) -> None:
    """The rule compares the rows pooled as `naive` and `bpp`: a Table A budget whose runs
    pool under other names would print "not measured" after hours of training."""
    specs = {s.name: s for s in st.RUNS}
    for budget, b in st.BUDGETS.items():
        if not {"handover", "freeze"} <= set(b.shifts):
            continue
        rows = {specs[r].pool or r for r in b.runs or st.STANDARD}
        assert {"naive", "bpp"} <= rows, f"budget {budget}: rows {sorted(rows)}"


def test_no_runs_key_changes_unnoticed(st: ModuleType, tmp_path: Path) -> None:
    pinned = json.loads(KEYS.read_text())
    now = _digests(st, tmp_path)
    changed = sorted(k for k in pinned.keys() & now.keys() if pinned[k] != now[k])
    assert not changed, (
        f"these runs' keys changed, so sim_table would train them again: {changed[:8]}; "
        "if that is meant, run `python -m tests.trainer.test_sim_budgets` and commit the file"
    )
    assert sorted(now.keys() - pinned.keys()) == [], "new runs: regenerate the pinned keys"
    assert sorted(pinned.keys() - now.keys()) == [], "runs gone: regenerate the pinned keys"


if __name__ == "__main__":
    import tempfile

    import trainer.core.provenance as prov

    prov.code_version = lambda: {"commit": None, "source_sha256": "CODE"}  # type: ignore[assignment]
    with tempfile.TemporaryDirectory() as d:
        digests = _digests(load_benchmark("sim_table"), Path(d))
    KEYS.parent.mkdir(exist_ok=True)
    KEYS.write_text(json.dumps(digests, indent=1, sort_keys=True) + "\n")
    print(f"{KEYS}: {len(digests)} run keys", file=sys.stderr)
