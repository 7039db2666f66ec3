"""`bpp-train --config RUN/config.json`: a saved run's configuration and episodes trained
again, the flags given overriding it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.trainer.factory import TINY
from trainer.cli import main as train_main


def _config(run: Path) -> dict:
    return json.loads((run / "config.json").read_text())


def test_a_saved_config_reruns_with_its_episodes_and_the_flags_given_override_it(
    dataset_dir: Path, tmp_path: Path
) -> None:
    first = tmp_path / "first"
    argv = [str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--threads", "1"]
    assert train_main([*argv, "--out", str(first), *TINY, "--steps", "3", "--lr", "2e-3"]) == 0
    saved = _config(first)
    assert saved["paths"] == [str(dataset_dir.resolve())]
    again = tmp_path / "again"
    # no PATH, --task or --method: all from the saved run; --steps given: overridden
    rc = train_main(["--config", str(first / "config.json"), "--out", str(again), "--steps", "2"])
    assert rc == 0
    new = _config(again)
    assert new["config"] == {**saved["config"], "steps": 2}
    assert new["paths"] == saved["paths"] and new["episodes"] == saved["episodes"]
    # the run folder itself names its config too
    third = tmp_path / "third"
    assert train_main(["--config", str(first), "--out", str(third), "--steps", "1"]) == 0
    assert _config(third)["config"]["lr"] == 2e-3


def test_config_errors_are_one_line_usage_errors(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = ["--out", str(tmp_path / "run")]
    assert train_main(["--config", str(tmp_path / "nope.json"), *out]) == 2
    assert "no such file; name a run's config.json" in capsys.readouterr().err
    (tmp_path / "other.json").write_text('{"schema": "something else"}')
    assert train_main(["--config", str(tmp_path / "other.json"), *out]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not a bpp-train config.json" in err


def test_preset_and_config_together_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"config": {"task": "fixed_password"}}))
    argv = ["--config", str(run), "--preset", "paper", "--out", str(tmp_path / "b")]
    assert train_main(argv) == 2
    assert "--preset and --config: pick one" in capsys.readouterr().err


def test_without_config_path_task_and_method_stay_required() -> None:
    with pytest.raises(SystemExit) as e:
        train_main(["--out", "x"])
    assert e.value.code == 2
