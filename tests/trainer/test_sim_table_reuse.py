"""benchmarks/sim_table.py reuses a finished run only when it was trained with the same
arguments: a changed preset or flag must retrain, never report a stale run."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _sim_table() -> ModuleType:
    spec = importlib.util.spec_from_file_location("sim_table", ROOT / "benchmarks/sim_table.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("sim_table", mod)
    spec.loader.exec_module(mod)
    return mod


def test_reuse_needs_same_arguments(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    st = _sim_table()
    calls: list[list[str]] = []

    def fake_run(cmd: list[str], log: Path) -> None:
        """Stands in for bpp-train: a run folder whose checkpoint is at --steps."""
        calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        step = int(cmd[cmd.index("--steps") + 1])
        (out / "checkpoint.json").write_text(json.dumps({"step": step}))

    monkeypatch.setattr(st, "_run", fake_run)
    spec = st.RunSpec("oracle", "oracle")
    b = st.BUDGETS["cpu"]
    run = st.train("variable_password", spec, tmp_path / "demos", b, tmp_path)
    st.train("variable_password", spec, tmp_path / "demos", b, tmp_path)
    assert len(calls) == 1  # same arguments, same step: reused

    other = st.Budget(**{**st.asdict(b), "preset": "medium"})
    st.train("variable_password", spec, tmp_path / "demos", other, tmp_path)
    assert len(calls) == 2 and "medium" in calls[1]  # another preset: retrained

    (run / st.TRAINED_WITH).unlink()  # a run from before the record: not trusted
    st.train("variable_password", spec, tmp_path / "demos", other, tmp_path)
    assert len(calls) == 3


def test_defaults_budget_is_the_users_path() -> None:
    """The `defaults` budget, whose table the README quotes as "no flags at all", must be
    what bpp-sim record, bpp-train and bpp-eval do when given no options."""
    from sim.cli import _parser as sim_parser
    from trainer.cli import parser as train_parser

    st = _sim_table()
    b = st.BUDGETS["defaults"]
    recorded = sim_parser().parse_args(["record", "variable_password", "out", "-n", "1"])
    trained = train_parser().parse_args(["d", "--task", "t", "--method", "bpp", "--out", "r"])
    assert b.image_size == recorded.image_size
    assert b.preset == trained.preset and b.steps is None
    assert b.train_flags == () and b.eval_flags == ()
