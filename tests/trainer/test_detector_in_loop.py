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

    sim_table = load_benchmark("sim_table")
    # The rollouts' seeds are none of the test or validation episodes' (50 each a shift).
    assert dil.ROLLOUT_SEED > sim_table.VALIDATION_SEED + 1000 > DEFAULT_SEED + 1000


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
