"""benchmarks/sim_table.py: a finished run is reused only when it was trained with the same
arguments and preset values (never a stale run under a new name), a run that does not
match is set aside rather than deleted, and the `defaults` budget runs exactly what a user
types with no options."""

from __future__ import annotations

import importlib.util
import json
import os
import sys
from pathlib import Path
from types import ModuleType

import pytest

from trainer.config import PRESETS

ROOT = Path(__file__).resolve().parents[2]
TASK = "variable_password"


def _sim_table() -> ModuleType:
    spec = importlib.util.spec_from_file_location("sim_table", ROOT / "benchmarks/sim_table.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("sim_table", mod)
    spec.loader.exec_module(mod)
    return mod


class FakeTools:
    """Stands in for bpp-sim, bpp-label, bpp-train and bpp-eval: records each command line
    and writes what the real tool would leave behind for sim_table to read."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []

    def trains(self) -> list[list[str]]:
        return [c for c in self.calls if "trainer.cli" in c]

    def __call__(self, cmd: list[str], log: Path) -> None:
        self.calls.append(cmd)
        if "trainer.cli" in cmd:
            out = Path(cmd[cmd.index("--out") + 1])
            out.mkdir(parents=True)
            step = int(cmd[cmd.index("--steps") + 1])
            (out / "checkpoint.json").write_text(json.dumps({"step": step}))
            (out / "metrics.jsonl").write_text(
                json.dumps({"step": step - 1, "loss": 0.1, "time_s": 1.0}) + "\n"
            )
        elif "sim.cli" in cmd:
            demos = Path(cmd[cmd.index("record") + 2])
            demos.mkdir(parents=True)
            for i in range(int(cmd[cmd.index("-n") + 1])):
                (demos / f"ep_{i}.mcap").write_bytes(b"")
        elif "trainer.eval_cli" in cmd:
            doc = {"policy_step": 8000, "episodes": 50, "success_rate": 1.0, "score": 1.0}
            doc |= {"success_ci95": [0.9, 1.0], "score_ci95": [0.9, 1.0], "detector": {}}
            Path(cmd[cmd.index("--out") + 1]).write_text(json.dumps(doc))


@pytest.fixture
def patched(monkeypatch: pytest.MonkeyPatch) -> tuple[ModuleType, FakeTools]:
    """sim_table with its tool runner replaced by a FakeTools."""
    st, tools = _sim_table(), FakeTools()
    monkeypatch.setattr(st, "_run", tools)
    return st, tools


def test_reuse_needs_same_arguments_and_preset(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    st, tools = patched
    spec, b = st.RunSpec("oracle", "oracle"), st.BUDGETS["cpu"]
    demos = tmp_path / "demos"
    run = st.train(TASK, spec, demos, b, tmp_path)
    st.train(TASK, spec, demos, b, tmp_path)
    assert len(tools.trains()) == 1  # same arguments, same step: reused

    # The same work folder spelled another way is the same run.
    monkeypatch.chdir(tmp_path.parent)
    st.train(TASK, spec, demos, b, Path(os.path.relpath(tmp_path)))
    assert len(tools.trains()) == 1

    other = st.Budget(**{**st.asdict(b), "preset": "medium"})
    st.train(TASK, spec, demos, other, tmp_path)
    assert len(tools.trains()) == 2 and "medium" in tools.trains()[1]
    # The run it replaced is set aside, not deleted.
    assert (run.with_name("oracle.replaced") / "checkpoint.json").exists()

    # An edited preset under an unchanged name is another run too.
    monkeypatch.setitem(PRESETS, "medium", PRESETS["medium"].replace(lr=5e-4))
    st.train(TASK, spec, demos, other, tmp_path)
    assert len(tools.trains()) == 3

    (run / st.TRAINED_WITH).unlink()  # a run from before the record: not trusted
    st.train(TASK, spec, demos, other, tmp_path)
    assert len(tools.trains()) == 4


def test_frozen_run_follows_its_encoder_source(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    st, tools = patched
    b, demos = st.BUDGETS["cpu"], tmp_path / "demos"
    current = st.RunSpec("current", "current")
    frozen = st.RunSpec("naive_frozen", "naive", frozen_from="current")
    st.train(TASK, current, demos, b, tmp_path)
    st.train(TASK, frozen, demos, b, tmp_path)
    st.train(TASK, frozen, demos, b, tmp_path)
    assert len(tools.trains()) == 2
    # The source retrained (another preset): the frozen run's encoders are stale.
    st.train(TASK, current, demos, st.Budget(**{**st.asdict(b), "preset": "medium"}), tmp_path)
    st.train(TASK, frozen, demos, b, tmp_path)
    assert len(tools.trains()) == 4


def test_defaults_budget_runs_what_a_user_types(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    """The README quotes the `defaults` table as "no flags at all": its command lines may
    add only where to write and how many threads and episodes to use."""
    st, tools = patched
    b = st.BUDGETS["defaults"]
    demos = st.record_demos(TASK, b, tmp_path)
    spec = st.RunSpec("bpp", "bpp")
    run = st.train(TASK, spec, demos, b, tmp_path)
    st.evaluate(run, spec, None, b)
    record, label, train, ev = (c[2:] for c in tools.calls)
    assert record == ["sim.cli", "record", TASK, str(demos), "-n", "150", "--image-size", "128"]
    from sim.cli import _parser as sim_parser

    assert sim_parser().parse_args(record[1:]).image_size == 128  # bpp-sim's own default
    assert label == ["labeler.cli", str(demos), "--task", TASK]
    steps = str(PRESETS["small"].steps)
    assert train == ["trainer.cli", str(demos), "--task", TASK, "--method", "bpp", "--preset",
                     "small", "--steps", steps, "--out", str(run), "--threads", "1"]  # fmt: skip
    from trainer.cli import parser as train_parser

    assert train_parser().parse_args(train[1:]).preset == "small"  # bpp-train's default
    assert ev == ["trainer.eval_cli", str(run), "--episodes", "50", "--out",
                  str(run / "eval_latency_default.json"), "--videos", "1"]  # fmt: skip
