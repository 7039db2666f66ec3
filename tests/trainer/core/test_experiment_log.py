"""`bpp-train --log tensorboard|wandb`: off by default, behind extras; a missing extra is one
line before anything is read, and TensorBoard gets the same rows as metrics.jsonl."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

from tests.trainer.factory import TINY
from trainer.cli import main as train_main
from trainer.core.experiment_log import missing_extra


def _installed(module: str) -> bool:
    return importlib.util.find_spec(module) is not None


def test_no_logger_by_default_and_no_logger_folder(dataset_dir: Path, tmp_path: Path) -> None:
    assert missing_extra("none") is None
    run = tmp_path / "run"
    argv = [str(dataset_dir), "--task", "fixed_password", "--method", "current", "--threads", "1"]
    assert train_main([*argv, "--out", str(run), *TINY, "--steps", "1"]) == 0
    assert not (run / "tensorboard").exists() and not (run / "wandb").exists()


@pytest.mark.skipif(_installed("wandb"), reason="wandb is installed: no missing extra to see")
def test_a_missing_extra_is_one_line_naming_the_install(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [str(tmp_path / "not_read"), "--task", "fixed_password", "--method", "bpp"]
    assert train_main([*argv, "--out", str(tmp_path / "run"), "--log", "wandb"]) == 2
    err = capsys.readouterr().err
    assert err == "bpp-train: --log wandb needs wandb: pip install 'bpp[wandb]'\n"
    assert not (tmp_path / "run").exists()  # refused before the run folder was made


@pytest.mark.skipif(not _installed("tensorboard"), reason="pip install 'bpp[tensorboard]'")
def test_tensorboard_gets_the_metrics_rows_and_the_held_out_error(
    dataset_dir: Path, tmp_path: Path
) -> None:
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    run = tmp_path / "run"
    argv = [str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--threads", "1"]
    flags = [*TINY, "--steps", "4", "--ckpt-every", "2", "--val-fraction", "0.34"]
    assert train_main([*argv, "--out", str(run), *flags, "--log", "tensorboard"]) == 0
    events = EventAccumulator(str(run / "tensorboard"))
    events.Reload()
    tags = events.Tags()["scalars"]
    assert {"train/loss", "train/lr", "val/val_chunk_mae"} <= set(tags)
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [(r["step"], r["loss"]) for r in rows if "loss" in r]
    logged = [(e.step, e.value) for e in events.Scalars("train/loss")]
    assert [s for s, _ in logged] == [s for s, _ in losses]
    assert [v for _, v in logged] == pytest.approx([v for _, v in losses], rel=1e-6)
