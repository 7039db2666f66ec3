"""benchmarks/detector_in_loop.py trains bpp on detected keyframes with the oracle-keyframe
run's own arguments, so the two rows it compares differ only in their keyframes."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.support.benchmarks import load_benchmark


def test_training_arguments_come_from_the_oracle_keyframe_run(tmp_path: Path) -> None:
    dil = load_benchmark("detector_in_loop")
    run = tmp_path / "bpp_long"
    run.mkdir()
    args = ["--task", "ingredient_insertion_easy", "--method", "bpp", "--steps", "16000"]
    (run / "sim_table_args.json").write_text(json.dumps({"args": args, "code": "x"}))
    assert dil.oracle_train_args(run) == args
    assert dil.flag(args, "--steps") == "16000"
    assert dil.flag(args, "--cameras") is None
    with pytest.raises(SystemExit, match=r"sim_table_args\.json: missing"):
        dil.oracle_train_args(tmp_path / "bpp")


def test_the_demos_resolution_is_read_from_the_record_stamp(tmp_path: Path) -> None:
    dil = load_benchmark("detector_in_loop")
    stamp = tmp_path / "demos.json"
    stamp.write_text(json.dumps({"args": ["variable_password", "-n", "450", "--image-size", "48"]}))
    assert dil._demo_size(stamp) == "48"
    with pytest.raises(SystemExit, match=r"demos\.json: missing"):
        dil._demo_size(tmp_path / "gone" / "demos.json")


def test_shifts_default_to_the_tasks_that_take_them() -> None:
    dil = load_benchmark("detector_in_loop")
    assert dil.takes_shifts("variable_password") and dil.takes_shifts("ingredient_insertion_easy")
    assert not dil.takes_shifts("drawer_search")


def test_a_study_taught_on_rollouts_has_its_own_folder_and_seeds_apart() -> None:
    dil = load_benchmark("detector_in_loop")
    assert dil.loop_folder(8000, 0) == "detector_loop"
    assert dil.loop_folder(16000, 0) == "detector_loop_16000"
    assert dil.loop_folder(16000, 100) == "detector_loop_16000_r100"
    from trainer.evaluation.eval_choices import DEFAULT_SEED

    budgets = load_benchmark("sim_budgets")
    # The rollouts' seeds are none of the test or validation episodes' (50 each a shift).
    assert dil.ROLLOUT_SEED > budgets.VALIDATION_SEED + 1000 > DEFAULT_SEED + 1000


def test_bpp_seeds_on_the_detector_labels_are_named_as_sim_tables_seeds() -> None:
    dil = load_benchmark("detector_in_loop")
    assert [dil.seed_run(i) for i in range(3)] == [
        "bpp_detector",
        "bpp_detector_s1",
        "bpp_detector_s2",
    ]


def test_bpp_trains_on_the_detector_labels_with_the_runs_arguments_seed_and_threads(
    tmp_path: Path,
) -> None:
    dil = load_benchmark("detector_in_loop")
    args = ["--task", "fixed_password", "--method", "bpp", "--steps", "96000"]
    side, run = tmp_path / "sidecars", tmp_path / "bpp_detector_s1"
    cmd = dil.train_command(["a.mcap", "b.mcap"], args, 1, side, run, 2)
    at = cmd.index("trainer.cli") + 1
    assert cmd[at : at + 2 + len(args)] == ["a.mcap", "b.mcap", *args]
    assert dil.flag(cmd, "--seed") == "1" and dil.flag(cmd, "--threads") == "2"
    assert dil.flag(cmd, "--sidecars") == str(side) and dil.flag(cmd, "--out") == str(run)
    first = dil.train_command(["a.mcap"], args, 0, side, run, 1)
    assert "--seed" not in first  # seed 0 is the oracle-keyframe run's own


class _FakeTools:
    """Stands in for bpp-distill, bpp-label, bpp-train and bpp-eval in detector_in_loop's
    main: records each command and leaves what the real tool would. A training stops at
    `stop_at` steps when set (a run killed before its end)."""

    def __init__(self) -> None:
        self.calls: list[list[str]] = []
        self.stop_at: int | None = None

    def of(self, module: str) -> list[list[str]]:
        return [c for c in self.calls if module in c]

    def __call__(self, cmd: list[str], log: Path) -> None:
        self.calls.append(cmd)
        out = Path(cmd[cmd.index("--out") + 1])
        if "trainer.distill_cli" in cmd:
            out.mkdir(parents=True)
            (out / "detector.json").write_text("{}")
        elif "labeler.cli" in cmd:
            for ep in (a for a in cmd if a.endswith(".mcap")):
                out.mkdir(parents=True, exist_ok=True)
                (out / f"{Path(ep).stem}.keyframes.json").write_text("{}")
        elif "trainer.cli" in cmd:
            out.mkdir(parents=True, exist_ok="--resume" in cmd)
            steps = int(cmd[cmd.index("--steps") + 1])
            step = steps if self.stop_at is None else self.stop_at
            (out / "checkpoint.json").write_text(json.dumps({"step": step}))
        elif "trainer.eval_cli" in cmd:
            run = Path(cmd[cmd.index("trainer.eval_cli") + 1])
            step = json.loads((run / "checkpoint.json").read_text())["step"]
            doc = {"policy_step": step, "episodes": 50, "success_rate": 0.5, "score": 0.5}
            out.write_text(json.dumps(doc))


def test_a_run_killed_before_its_end_is_resumed_and_its_evaluation_redone(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    dil = load_benchmark("detector_in_loop")
    sim_table = load_benchmark("sim_table")
    tools = _FakeTools()
    monkeypatch.setattr(dil, "_run", tools)
    task = "drawer_search"  # takes no shifts: one evaluation a run
    base = tmp_path / "work" / task
    (base / "demos").mkdir(parents=True)
    for i in range(3):
        (base / "demos" / f"ep_{i}.mcap").write_bytes(b"")
    (base / "demos.json").write_text(json.dumps({"args": [task, "-n", "3"]}))
    oracle = base / "bpp"
    oracle.mkdir()
    args = ["--task", task, "--method", "bpp", "--steps", "16000"]
    (oracle / "sim_table_args.json").write_text(json.dumps({"args": args, "code": "x"}))
    # The oracle-keyframe row reads the file sim_table's evaluate names for shift none.
    stem = sim_table.eval_name("none", None, None)
    (oracle / f"{stem}.json").write_text(
        json.dumps({"policy_step": 16000, "episodes": 50, "success_rate": 0.6, "score": 0.6})
    )
    argv = ["detector_in_loop.py", "--work", str(tmp_path / "work"), "--task", task]
    argv += ["--demos", "3", "--oracle-runs", "bpp", "--docs", str(tmp_path / "docs")]
    (tmp_path / "docs").mkdir()

    def study() -> dict:
        monkeypatch.setattr("sys.argv", argv)
        dil.main()
        return json.loads((tmp_path / "docs" / "detector_in_loop.json").read_text())

    tools.stop_at = 7000  # killed at a checkpoint
    doc = study()
    run = base / "detector_loop_16000" / "bpp_detector"
    assert "--resume" not in tools.of("trainer.cli")[0]
    assert dil.training_state(run, 16000) == "resume"
    assert json.loads((run / "eval.json").read_text())["policy_step"] == 7000

    tools.stop_at = None
    doc = study()
    trains, evals = tools.of("trainer.cli"), tools.of("trainer.eval_cli")
    assert len(trains) == 2 and trains[1] == [*trains[0], "--resume"]  # continued, as it was
    assert len(evals) == 2  # the 7,000-step evaluation was stale
    assert json.loads((run / "eval.json").read_text())["policy_step"] == 16000
    assert doc["rows"][0]["oracle_keyframes"]["success"] == pytest.approx(0.6)
    assert doc["rows"][0]["detector"]["success"] == pytest.approx(0.5)

    study()  # finished and evaluated: nothing runs again
    assert len(tools.of("trainer.cli")) == 2 and len(tools.of("trainer.eval_cli")) == 2
    assert len(tools.of("trainer.distill_cli")) == 1 and len(tools.of("labeler.cli")) == 1


def test_pooled_rows_need_every_seed(tmp_path: Path) -> None:
    dil = load_benchmark("detector_in_loop")
    runs = [tmp_path / "bpp", tmp_path / "bpp_s1"]
    for r in runs:
        r.mkdir()
    doc = {"policy_step": 1, "episodes": 50, "success_rate": 0.5, "score": 0.5}
    (runs[0] / "eval.json").write_text(json.dumps(doc))
    assert dil._pooled(runs, "eval.json") is None  # seed 1 not evaluated
    (runs[1] / "eval.json").write_text(json.dumps({**doc, "success_rate": 0.7}))
    pooled = dil._pooled(runs, "eval.json")
    assert pooled is not None and pooled["success"] == pytest.approx(0.6)
    assert (pooled["n"], pooled["seeds"]) == (100, 2)
