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

from trainer.core.config import PRESETS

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
            out.mkdir(parents=True, exist_ok="--resume" in cmd)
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
            episodes = int(cmd[cmd.index("--episodes") + 1])
            doc = {"policy_step": 8000, "episodes": episodes, "success_rate": 1.0, "score": 1.0}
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


def test_threads_reach_the_trainer_and_are_not_part_of_a_runs_key(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    st, tools = patched
    spec, b = st.RunSpec("oracle", "oracle"), st.BUDGETS["cpu"]
    st.train(TASK, spec, tmp_path / "demos", st.replace(b, threads=2), tmp_path)
    cmd = tools.trains()[0]
    assert cmd[cmd.index("--threads") + 1] == "2"
    # The same run asked for with one thread is the same weights: reused, not retrained.
    st.train(TASK, spec, tmp_path / "demos", b, tmp_path)
    assert len(tools.trains()) == 1


def test_a_run_stopped_mid_training_is_resumed_not_restarted(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A table killed while a run trained picks it up with `bpp-train --resume` from its
    last checkpoint when the run's arguments still match; otherwise it starts over, the
    unfinished run set aside."""
    st, tools = patched
    spec, b, demos = st.RunSpec("oracle", "oracle"), st.BUDGETS["cpu"], tmp_path / "demos"

    def killed(cmd: list[str], log: Path) -> None:  # one checkpoint written, then killed
        out = Path(cmd[cmd.index("--out") + 1])
        out.mkdir(parents=True)
        (out / "checkpoint.json").write_text(json.dumps({"step": 3000}))
        raise RuntimeError("exit -9")

    monkeypatch.setattr(st, "_run", killed)
    with pytest.raises(RuntimeError):
        st.train(TASK, spec, demos, b, tmp_path)
    monkeypatch.setattr(st, "_run", tools)
    run = st.train(TASK, spec, demos, b, tmp_path)
    assert "--resume" in tools.trains()[0] and not (tmp_path / TASK / "oracle.replaced").exists()
    assert (run / st.TRAINED_WITH).exists() and not st._training_stamp(run).exists()

    monkeypatch.setattr(st, "_run", killed)
    other = st.Budget(**{**st.asdict(b), "preset": "medium"})
    with pytest.raises(RuntimeError):  # the finished run set aside for another preset's
        st.train(TASK, spec, demos, other, tmp_path)
    monkeypatch.setattr(st, "_run", tools)
    st.train(TASK, spec, demos, b, tmp_path)  # back to the first preset: not that run's
    assert "--resume" not in tools.trains()[1]
    assert (tmp_path / TASK / "oracle.replaced" / "checkpoint.json").exists()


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
    assert ev == ["trainer.eval_cli", str(run), "--episodes", "50", "--videos", "1",
                  "--out", str(run / "eval_latency_default.json")]  # fmt: skip


def test_an_evaluation_is_reused_only_for_the_same_arguments_step_and_code(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    st, tools = patched
    b, spec = st.BUDGETS["shift"], st.RunSpec("naive", "naive")
    run = st.train(TASK, spec, tmp_path / "demos", b, tmp_path)

    def evals() -> list[list[str]]:
        return [c for c in tools.calls if "trainer.eval_cli" in c]

    st.evaluate(run, spec, None, b, "handover")
    st.evaluate(run, spec, None, b, "handover")
    assert len(evals()) == 1 and "--shift" in evals()[0] and "handover" in evals()[0]
    st.evaluate(run, spec, None, b, "freeze")  # another shift: another evaluation
    assert len(evals()) == 2
    import trainer.core.provenance as prov

    other = {**prov.code_version(), "source_sha256": "0" * 64}
    monkeypatch.setattr(prov, "code_version", lambda: other)
    st.evaluate(run, spec, None, b, "handover")  # the code changed: evaluated again
    assert len(evals()) == 3
    st.train(TASK, spec, tmp_path / "demos", b, tmp_path)  # and the run retrained
    assert len(tools.trains()) == 2


def test_an_evaluation_is_redone_for_other_episodes_flags_or_a_later_step(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    st, tools = patched
    b, spec = st.BUDGETS["shift"], st.RunSpec("naive", "naive")
    run = st.train(TASK, spec, tmp_path / "demos", b, tmp_path)

    def evals() -> int:
        return len([c for c in tools.calls if "trainer.eval_cli" in c])

    assert st.evaluate(run, spec, None, b).episodes == b.episodes
    row = st.evaluate(run, spec, None, st.replace(b, episodes=10))
    assert evals() == 2 and row.episodes == 10  # the row is the new evaluation's
    st.evaluate(run, spec, None, st.replace(b, episodes=10, eval_flags=("--detector-fpr", "0.1")))
    assert evals() == 3
    st.evaluate(run, spec, None, st.replace(b, episodes=10, eval_flags=("--detector-fpr", "0.1")))
    assert evals() == 3  # the same again: reused
    step = json.loads((run / "checkpoint.json").read_text())["step"]
    (run / "checkpoint.json").write_text(json.dumps({"step": step + 1000}))  # trained on
    st.evaluate(run, spec, None, st.replace(b, episodes=10, eval_flags=("--detector-fpr", "0.1")))
    assert evals() == 4


def test_a_run_at_another_step_is_trained_again(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    st, tools = patched
    spec, b = st.RunSpec("oracle", "oracle"), st.BUDGETS["cpu"]
    run = st.train(TASK, spec, tmp_path / "demos", b, tmp_path)
    (run / "checkpoint.json").write_text(json.dumps({"step": 10}))  # its record says done
    st.train(TASK, spec, tmp_path / "demos", b, tmp_path)
    assert len(tools.trains()) == 2


def test_demos_are_recorded_again_only_for_other_arguments_or_code(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    st, tools = patched
    b = st.BUDGETS["tiny"]

    def records() -> int:
        return len([c for c in tools.calls if "sim.cli" in c])

    demos = st.record_demos(TASK, b, tmp_path)
    st.record_demos(TASK, b, tmp_path)
    assert records() == 1  # same arguments and code: reused (and labeled again, cheaply)
    (demos / "stale.mcap").write_bytes(b"")
    st.record_demos(TASK, st.replace(b, image_size=b.image_size * 2), tmp_path)
    assert records() == 2 and not (demos / "stale.mcap").exists()  # the old demos removed
    import trainer.core.provenance as prov

    other = {**prov.code_version(), "source_sha256": "0" * 64}
    monkeypatch.setattr(prov, "code_version", lambda: other)
    st.record_demos(TASK, st.replace(b, image_size=b.image_size * 2), tmp_path)
    assert records() == 3


def test_table_a_pools_seeds_and_applies_the_preregistered_rule() -> None:
    st = _sim_table()
    sr = sys.modules["shift_report"]
    rows = []
    for run, rates in (
        ("naive", (0.8, 0.3, 0.3)),
        ("naive_s1", (0.7, 0.2, 0.4)),
        ("bpp", (0.8, 0.7, 0.8)),
        ("bpp_s1", (0.8, 0.8, 0.7)),
    ):
        for shift, r in zip(sr.SHIFTS, rates, strict=True):
            rows.append(st.EvalRow(run, run.split("_")[0], "", shift, 50, r, [], r, []))
    table = st.table_a(rows)
    assert set(table) == {"naive", "bpp"}
    cell = table["naive"]["handover"]
    assert (cell.successes, cell.episodes, cell.seeds) == (25, 100, 2)
    assert sr.verdict(table["naive"], table["bpp"]) == "reproduced"
    level = {s: sr.Cell(40, 50, 0.9, 1) for s in sr.SHIFTS}
    assert sr.verdict(level, level) == "refuted at this scale"
    ahead = {**level, "handover": sr.Cell(48, 50, 1.0, 1)}  # one shift only
    assert sr.verdict(level, ahead) == "inconclusive"
    assert sr.verdict({}, level) == "not measured"


def test_a_shifted_table_renders_table_a_its_verdict_and_every_evaluation() -> None:
    st = _sim_table()
    sr = sys.modules["shift_report"]
    b = st.BUDGETS["password_shift_96k"]
    runs = {  # run -> success on none, handover, freeze (50 episodes each)
        "bpp_96k_p4": (0.40, 0.80, 0.80),
        "bpp_96k_p4_s1": (0.40, 0.80, 0.80),
        "naive_paper_96k_p4": (0.40, 0.30, 0.30),
        "naive_paper_96k_p4_s1": (0.40, 0.30, 0.30),
    }
    method = {"bpp_96k_p4": "bpp", "bpp_96k_p4_s1": "bpp"}
    rows = [
        st.EvalRow(run, method.get(run, "naive"), "", shift, 50, r, [r - 0.1, r + 0.1], r, [])
        for run, rates in runs.items()
        for shift, r in zip(sr.SHIFTS, rates, strict=True)
    ]
    for row in rows:
        row.score_ci95 = row.success_ci95
    expert = {s: sr.Cell(50, 50, 1.0, 1) for s in sr.SHIFTS}
    md = st.markdown({"fixed_password": rows}, b, "python benchmarks/sim_table.py", 60.0,
                     {"fixed_password": expert})  # fmt: skip
    assert "## Table A: fixed_password" in md
    assert "| bpp (oracle keyframes) | 2 | **0.40** [0.31, 0.50] · 0.400 |" in md  # 40/100
    assert "| naive | 2 | **0.40** [0.31, 0.50] · 0.400 | **0.30**" in md
    assert "score 0.714 (best deterministic)" in md  # fixed_password's memoryless ceiling
    assert "**Verdict: reproduced.**" in md
    every = md.split("## Every evaluation", 1)[1]
    assert every.count("| fixed_password | ") == 12  # 4 runs x 3 shifts
    assert "| fixed_password | naive_paper_96k_p4_s1 | naive | freeze |  | **0.30**" in every


def test_memoryless_ceilings_of_the_password_tasks() -> None:
    _sim_table()
    sr = sys.modules["shift_report"]
    c = sr.memoryless_ceilings(*sr.task_passwords("variable_password"))
    assert round(c["success_deterministic"], 2) == 0.41
    assert round(c["score_deterministic"], 2) == 0.85
    assert 0.41 < c["success_stochastic"] < 1.0
    # fixed_password's 1112134: after a 1 comes 1, 1, 2 or 3, so no memoryless policy
    # enters it surely; drawing them 2:1:1 does with (1/2)^2 (1/4) (1/4) = 1/64. The score
    # is per position: 1 -> 3 -> 4 -> 2 -> 1 presses 1342134, 5 of 7 in place ("always 1",
    # 1111111, only 4).
    f = sr.memoryless_ceilings(*sr.task_passwords("fixed_password"))
    assert f["success_deterministic"] == 0.0
    assert f["success_stochastic"] == pytest.approx(1 / 64)
    assert f["score_deterministic"] == pytest.approx(5 / 7)
    assert sr.task_passwords("fixed_password_layout") == sr.task_passwords("fixed_password")
    assert sr.task_passwords("drawer_search") is None
    # A button outside the password can pay: 1 2 3 1 2 gets 4 of 12112, the best over
    # buttons 1 and 2 alone (1 2 1 2 1 or 1 1 1 1 1) 3.
    assert sr.best_hamming("12112", "12") == 3 and sr.best_hamming("12112", "123") == 4


def test_table_b_runs_train_on_the_first_n_recorded_demos(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    st, tools = patched
    b = st.BUDGETS["data"]
    assert b.recorded == 450 and b.demos == 150 and b.work_name == "shift"
    demos = st.record_demos(TASK, b, tmp_path)
    files = sorted(str(p) for p in demos.glob("*.mcap"))
    by_name = {s.name: s for s in st.RUNS}
    st.train(TASK, by_name["naive_n50"], demos, b, tmp_path)
    st.train(TASK, by_name["naive"], demos, b, tmp_path)
    small, base = (c[3 : c.index("--task")] for c in tools.trains())
    assert small == files[:50] and base == files[:150]
    assert st._record(tmp_path / TASK / "naive_n50")["demos"] == 50


def test_a_budget_without_its_own_runs_trains_the_standard_set_only(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    """Ablations, extra seeds and longer runs are added to RUNS for studies that name them;
    a budget that names none (here `tiny`) must not start training them."""
    st, tools = patched
    assert st.BUDGETS["tiny"].runs is None
    st.main(["--budget", "tiny", "--tasks", TASK, "--work", str(tmp_path / "w"),
             "--docs", str(tmp_path / "d"), "--jobs", "1"])  # fmt: skip
    trained = {Path(c[c.index("--out") + 1]).name for c in tools.trains()}
    assert trained == set(st.STANDARD)
    assert len(st.RUNS) > len(st.STANDARD)  # there are others, and they stayed out


def test_a_rerun_rewrites_the_table_and_keeps_the_analysis_written_below_it(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path
) -> None:
    """Reproducing a table must not erase what a person wrote about it: the text below the
    HAND_WRITTEN line survives the rerun, the generated part above it is replaced."""
    st, _ = patched
    argv = ["--budget", "tiny", "--tasks", TASK, "--work", str(tmp_path / "w"),
            "--docs", str(tmp_path / "d"), "--jobs", "1"]  # fmt: skip
    st.main(argv)
    report = tmp_path / "d" / "sim_table.md"  # tiny shares the main table's file
    first = report.read_text()
    assert st.HAND_WRITTEN not in first  # a file without the line is all generated
    analysis = "\n## Reading the table\n\nbpp leads; see the intervals.\n"
    report.write_text("stale generated text\n\n" + st.HAND_WRITTEN + analysis)
    st.main(argv)
    again = report.read_text()
    assert "stale generated text" not in again
    assert again.split(st.HAND_WRITTEN)[0].startswith(first.split("\n")[0])  # the title
    assert again.endswith(st.HAND_WRITTEN + analysis)
    assert again.count(st.HAND_WRITTEN) == 1


def test_a_shifted_budget_writes_table_a_and_its_verdict_into_the_docs(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    st, tools = patched
    sr = sys.modules["shift_report"]
    b = st.replace(st.BUDGETS["tiny"], shifts=sr.SHIFTS, runs=("naive", "bpp"))
    monkeypatch.setitem(st.BUDGETS, "tiny_shift", b)
    expert = {s: sr.Cell(2, 2, 1.0, 1) for s in sr.SHIFTS}
    monkeypatch.setattr(st, "expert_gate", lambda task, budget: expert)
    argv = ["--budget", "tiny_shift", "--tasks", TASK, "--work", str(tmp_path / "w"),
            "--docs", str(tmp_path / "d"), "--jobs", "1"]  # fmt: skip
    assert st.main(argv) == 0
    evals = [c for c in tools.calls if "trainer.eval_cli" in c]
    assert len(evals) == 2 * len(sr.SHIFTS)  # every run on every shift, no latency sweep
    doc = json.loads((tmp_path / "d" / "sim_table_tiny_shift.json").read_text())
    table = doc["table_a"][TASK]
    assert set(table["rows"]) == {"naive", "bpp"} and table["rule"] == sr.RULE
    assert table["rows"]["bpp"]["handover"]["episodes"] == b.episodes
    assert table["verdict"] == "refuted at this scale"  # the fake tools: 1.00 everywhere
    assert table["expert"]["freeze"]["successes"] == 2
    md = (tmp_path / "d" / "sim_table_tiny_shift.md").read_text()
    assert f"## Table A: {TASK}" in md and "**Verdict: refuted at this scale.**" in md


def test_keep_hand_written_takes_the_line_only_on_a_line_of_its_own() -> None:
    st = _sim_table()
    mark = st.HAND_WRITTEN
    assert st.keep_hand_written("# table\n", None) == "# table\n"
    assert st.keep_hand_written("# table\n", "# old table\nnotes\n") == "# table\n"
    kept = st.keep_hand_written("# table\n\n\n", f"# old\n{mark}\nmine\n")
    assert kept == f"# table\n\n{mark}\nmine\n"
    # Quoted inside a sentence it is not the line, and nothing is taken from there.
    assert st.keep_hand_written("# t\n", f"see `{mark}` below\n") == "# t\n"
    # Written on Windows: the hand-written part comes back byte for byte.
    assert st.keep_hand_written("# t\n", f"# old\r\n{mark}\r\nmine\r\n").endswith(
        f"{mark}\r\nmine\r\n"
    )
    with pytest.raises(ValueError, match="HAND_WRITTEN"):  # it would multiply on reruns
        st.keep_hand_written(f"# t\n{mark}\n", None)


def test_a_report_that_cannot_be_read_or_written_is_left_as_it_was(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    st = _sim_table()
    report = tmp_path / "sim_table_x.md"
    latin1 = b"Table\n" + st.HAND_WRITTEN.encode() + "\nnotes \xe9\n".encode("latin-1")
    report.write_bytes(latin1)
    assert st.write_report(report, "# new\n") == tmp_path / "sim_table_x.generated.md"
    assert report.read_bytes() == latin1  # not decoded wrongly, not replaced
    assert (tmp_path / "sim_table_x.generated.md").read_text() == "# new\n"
    report.write_text(f"# old\n{st.HAND_WRITTEN}\nnotes\n")
    before = report.read_bytes()

    def no_replace(src: str, dst: str) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", no_replace)
    with pytest.raises(OSError, match="No space"):
        st.write_report(report, "# new\n")
    assert report.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "sim_table_x.generated.md",
        "sim_table_x.md",
    ]  # no temp file left


def test_step_ratios_go_by_method_not_by_run_name() -> None:
    st = _sim_table()
    row = st.EvalRow
    rows = [
        row("bpp_long", "bpp", "0 s", step_ms=120.0),
        row("bpp_long_s1", "bpp", "0 s", step_ms=160.0),
        row("current_long", "current", "", step_ms=100.0),
        row("naive_long", "naive", "", error="exit 143"),
    ]
    ratios = st.step_ratios(rows)
    assert ratios["bpp/current"] == pytest.approx(1.4)  # the median of 120 and 160 over 100
    assert ratios["naive/bpp"] != ratios["naive/bpp"]  # naive did not train: nan
    assert st._ratio_text(ratios["naive/bpp"]) == "n/a"


def test_any_code_reuses_runs_of_other_source_code_and_names_their_commit(
    patched: tuple[ModuleType, FakeTools], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import trainer.core.provenance as provenance

    st, tools = patched
    spec, b = st.RunSpec("oracle", "oracle"), st.BUDGETS["cpu"]
    demos = tmp_path / "demos"
    run = st.train(TASK, spec, demos, b, tmp_path)
    assert st.trained_commit(run) is None  # trained by today's code
    real = provenance.code_version()
    monkeypatch.setattr(
        provenance, "code_version", lambda: {**real, "source_sha256": "f" * 64, "commit": "c0de"}
    )
    st.train(TASK, spec, demos, st.replace(b, any_code=True), tmp_path)
    assert len(tools.trains()) == 1  # same arguments and preset: reused across code
    assert st.trained_commit(run) == (real["commit"] or "unknown")[:12]
    st.train(TASK, spec, demos, b, tmp_path)
    assert len(tools.trains()) == 2  # without --any-code, other code is another run
    other = st.Budget(**{**st.asdict(b), "preset": "medium", "any_code": True})
    st.train(TASK, spec, demos, other, tmp_path)
    assert len(tools.trains()) == 3  # --any-code never reuses other arguments
