"""The run folder: one trainer at a time (a lock), a trained run never overwritten."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from trainer.core.checkpoint import save_checkpoint
from trainer.train.run_folder import (
    LOCK_NAME,
    ResumeFlagError,
    RunFolderError,
    check_resume_stop,
    claim,
    trained_run,
)


def _checkpoint(run: Path, step: int = 3) -> None:
    t = {"w": torch.ones(2)}
    save_checkpoint(run, step, t, t, {}, {"config": {}})


def test_a_second_claim_is_refused_naming_the_holder(tmp_path):
    run = tmp_path / "run"
    with claim(run, resume=False):
        assert (run / LOCK_NAME).read_text().strip() == str(os.getpid())
        for resume in (False, True):
            with pytest.raises(RunFolderError) as e, claim(run, resume):
                pass
            assert str(e.value) == (
                f"{run} is in use by another bpp-train (pid {os.getpid()}); wait for it "
                "to finish or pass another --out"
            )
    with claim(run, resume=False):  # released when the holder is done
        pass


def test_a_trained_run_is_refused_unless_resumed(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "metrics.jsonl").write_text('{"step": 0}\n')
    (run / "config.json").write_text("{}")
    assert trained_run(run) is None  # nothing a resume could continue
    _checkpoint(run, 3)
    assert trained_run(run) == "a checkpoint at step 3"
    held = r"holds a trained run \(a checkpoint at step 3\)"
    with pytest.raises(RunFolderError, match=held), claim(run, resume=False):
        pass
    with claim(run, resume=True):
        pass
    (run / "checkpoint.json").write_text("{damaged")
    assert trained_run(run) == "a damaged checkpoint (checkpoint.json)"


def test_a_file_as_the_run_folder_is_one_line(tmp_path):
    f = tmp_path / "run"
    f.write_text("not a folder")
    with pytest.raises(RunFolderError, match="cannot be used as a run folder"), claim(f, False):
        pass


def test_resume_below_the_checkpoint_step_is_a_usage_error(tmp_path):
    check_resume_stop(tmp_path, 4, 4, "--steps")
    check_resume_stop(tmp_path, 4, 5, "--steps")
    with pytest.raises(ResumeFlagError, match="checkpoint is at step 4; --steps 3 is below"):
        check_resume_stop(tmp_path, 4, 3, "--steps")
