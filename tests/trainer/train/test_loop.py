"""End-to-end training through the CLI: the loss falls, resume is exact, NaN stops a run."""

from __future__ import annotations

import itertools
import json
import pickle
from pathlib import Path

import numpy as np
import pytest

from data_schemas.tasks import get_task
from tests.trainer.factory import CAMS, TINY, write_episode, write_sidecar
from trainer.cli import main
from trainer.core.checkpoint import load_checkpoint
from trainer.core.config import PRESETS
from trainer.data.episodes import load_episode
from trainer.data.frame_cache import CachedFrames
from trainer.train.loop import lr_at


def _run(data: Path, out: Path, *extra: str, method: str = "bpp") -> int:
    return main(
        [
            str(data),
            "--task",
            "fixed_password",
            "--method",
            method,
            "--out",
            str(out),
            *TINY,
            *extra,
        ]
    )


def _metrics(run: Path) -> list[dict]:
    return [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_tiny_bpp_run_learns_and_writes_the_run_folder(dataset_dir, tmp_path):
    run = tmp_path / "run"
    assert _run(dataset_dir, run, "--steps", "60") == 0
    rows = _metrics(run)
    assert [r["step"] for r in rows] == list(range(60))
    for key in ("step", "loss", "time_s", "lr", "samples_per_s"):
        assert all(key in r for r in rows)
    losses = [r["loss"] for r in rows]
    assert np.mean(losses[-10:]) < 0.7 * np.mean(losses[:10])
    assert (run / "loss.png").stat().st_size > 1000
    assert load_checkpoint(run).step == 60
    saved = json.loads((run / "config.json").read_text())
    assert saved["config"]["method"] == "bpp"
    assert len(saved["code"]["source_sha256"]) == 64 and "commit" in saved["code"]


def test_resume_continues_exactly(dataset_dir, tmp_path):
    straight, split = tmp_path / "straight", tmp_path / "split"
    args = ("--steps", "8", "--ckpt-every", "3")
    assert _run(dataset_dir, straight, *args, method="ptp") == 0
    assert _run(dataset_dir, split, *args, "--stop-at", "4", method="ptp") == 0
    assert load_checkpoint(split).step == 4
    assert _run(dataset_dir, split, *args, "--resume", method="ptp") == 0
    a, b = _metrics(straight), _metrics(split)
    assert [r["step"] for r in b] == list(range(8))
    assert [(r["loss"], r["lr"], r["grad_norm"]) for r in a] == [
        (r["loss"], r["lr"], r["grad_norm"]) for r in b
    ]
    ca, cb = load_checkpoint(straight), load_checkpoint(split)
    assert all(np.array_equal(ca.ema[k].numpy(), cb.ema[k].numpy()) for k in ca.ema)
    # Resuming as another method is refused instead of silently continuing the saved one.
    assert _run(dataset_dir, split, *args, "--resume", method="naive") == 1


def test_resume_keeps_the_runs_own_schedule(dataset_dir, tmp_path):
    """A bare --resume continues the saved run's steps and checkpoint cadence, not the
    default preset's (whose 8,000 steps would re-stretch the run's lr schedule)."""
    run = tmp_path / "run"
    assert _run(dataset_dir, run, "--steps", "6", "--ckpt-every", "5", "--stop-at", "3") == 0
    assert main([str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--out",
                 str(run), "--resume"]) == 0  # fmt: skip
    assert load_checkpoint(run).step == 6
    assert [r["step"] for r in _metrics(run) if "loss" in r] == list(range(6))
    cfg = json.loads((run / "config.json").read_text())["config"]
    assert (cfg["steps"], cfg["ckpt_every"], cfg["image_size"]) == (6, 5, 32)
    # A flag given on resume still changes what it names.
    assert _run(dataset_dir, run, "--steps", "7", "--resume") == 0
    assert load_checkpoint(run).step == 7


def _nan_dataset(root: Path) -> Path:
    d = root / "nan_eps"
    d.mkdir()
    ep = write_episode(d / "n.mcap", seed=9, nan_action_at=40)
    write_sidecar(ep, "fixed_password", (0.6, 1.6))
    return d


def test_nan_in_the_batch_stops_with_exit_3_and_saves_nothing(tmp_path, capsys):
    run = tmp_path / "run"
    assert _run(_nan_dataset(tmp_path), run, "--steps", "5", method="current") == 3
    assert "NaN" in capsys.readouterr().err
    assert not list(run.glob("*.safetensors")) and not (run / "checkpoint.json").exists()


def test_huge_lr_is_detected_within_one_step(dataset_dir, tmp_path, capsys):
    run = tmp_path / "run"
    rc = _run(
        dataset_dir,
        run,
        "--steps",
        "6",
        "--ckpt-every",
        "2",
        "--lr",
        "1e6",
        "--warmup-steps",
        "1",
        method="current",
    )
    assert rc == 3
    err = capsys.readouterr().err
    assert "step 0" in err and "lower --lr" in err
    assert not list(run.glob("*.safetensors"))


def test_lr_schedule_warms_up_then_decays():
    cfg = PRESETS["small"].replace(steps=100, warmup_steps=10, lr=1.0, min_lr_ratio=0.1)
    lrs = [lr_at(s, cfg) for s in range(100)]
    assert lrs[0] == pytest.approx(0.1) and lrs[9] == pytest.approx(1.0)
    assert all(a >= b for a, b in itertools.pairwise(lrs[10:]))
    assert lrs[-1] >= 0.1 and lrs[-1] < 0.11


def test_usage_errors_and_missing_episodes(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["x", "--task", "fixed_password", "--method", "magic", "--out", str(tmp_path)])
    assert e.value.code == 2
    assert (
        main(
            [
                str(tmp_path / "nope"),
                "--task",
                "fixed_password",
                "--method",
                "bpp",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 1
    )
    assert "no such file" in capsys.readouterr().err


def test_a_missing_path_beside_good_ones_is_refused_not_skipped(dataset_dir, tmp_path, capsys):
    """A mistyped PATH would silently train on less data; it stops the run instead."""
    typo = tmp_path / "episodes_typo"
    args = ["--task", "fixed_password", "--method", "current", "--out", str(tmp_path / "r")]
    assert main([str(dataset_dir), str(typo), *args]) == 1
    assert f"{typo}: no such file or folder" in capsys.readouterr().err


def test_loader_workers_give_the_same_batches(dataset_dir, tmp_path):
    a, b = tmp_path / "w0", tmp_path / "w1"
    assert _run(dataset_dir, a, "--steps", "3", "--num-workers", "0", method="current") == 0
    assert _run(dataset_dir, b, "--steps", "3", "--num-workers", "1", method="current") == 0
    assert [r["loss"] for r in _metrics(a)] == [r["loss"] for r in _metrics(b)]


def test_frame_caches_pickle_by_file_name_not_by_content(dataset_dir, tmp_path):
    ep = load_episode(
        next(dataset_dir.glob("*.mcap")),
        get_task("fixed_password"),
        "current",
        CAMS,
        32,
        tmp_path / "c",
    )
    blob = pickle.dumps(ep.cameras[0])  # what a DataLoader worker receives
    assert len(blob) < ep.cameras[0].frames.nbytes // 4
    again = pickle.loads(blob)
    assert isinstance(again, CachedFrames)
    assert np.array_equal(again.frames, ep.cameras[0].frames)
