"""benchmarks/train_step.py: the encoder flags reach the timed trainers, and --bf16 times
every method it is given."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.benchmarks import load_benchmark


def test_encoder_overrides_reach_the_timed_trainer(tmp_path: Path) -> None:
    ts = load_benchmark("train_step")
    data = ts.make_episodes(tmp_path, 2)
    run = ts.setup(data, tmp_path / "cache", "oracle", 1, "fp32", 1,
                   image_encoder="patch", feature_stride=8)  # fmt: skip
    cfg = run["trainer"].cfg
    assert (cfg.image_encoder, cfg.feature_stride, cfg.method) == ("patch", 8, "oracle")


def test_bf16_is_timed_for_every_method(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    ts = load_benchmark("train_step")
    argv = ["train_step.py", "--episodes", "2", "--steps", "1", "--rounds", "1", "--groups",
            "1", "--methods", "current,oracle", "--bf16", "--threads", "1"]  # fmt: skip
    monkeypatch.setattr("sys.argv", argv)
    assert ts.main() == 0
    out = capsys.readouterr().out
    for method in ("current", "oracle"):
        line = next(x for x in out.splitlines() if x.startswith(method) and "bf16/fp32" in x)
        assert float(line.rsplit("=", 1)[1]) > 0
