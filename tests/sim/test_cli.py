"""`bpp-sim list` and `bpp-sim record`."""

from __future__ import annotations

from pathlib import Path

import pytest

from data_schemas.readers import discover, open_episode
from sim.cli import main


def test_list_prints_every_task_with_its_signal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    out = capsys.readouterr().out
    for style in ("steady", "quick", "deliberate", "searcher"):
        assert any(line.startswith(f"style {style}") for line in out.splitlines())
    assert "held out" in next(line for line in out.splitlines() if "searcher" in line)
    for name, signal in [
        ("drawer_search", "drawer_open"),
        ("fixed_password", "button_pressed"),
        ("variable_password", "button_pressed"),
        ("ingredient_insertion", "lemon_released"),
    ]:
        assert any(name in line and signal in line for line in out.splitlines())


def test_record_writes_one_file_per_seed_and_a_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rc = main(
        [
            "record",
            "variable_password",
            str(tmp_path),
            "-n",
            "2",
            "--seed",
            "7",
            "--image-size",
            "24",
        ]
    )
    out = capsys.readouterr().out.splitlines()
    assert rc == 0
    assert [p.name for p in discover([tmp_path])] == [
        "variable_password_0007.mcap",
        "variable_password_0008.mcap",
    ]
    assert "variable_password_0007.mcap" in out[0] and "success=true" in out[0]
    assert out[-1].startswith("recorded 2/2") and "success rate 2/2" in out[-1]


def test_record_unknown_task_is_one_clear_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["record", "nope", str(tmp_path)]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "unknown sim task 'nope'" in err
    assert "drawer_search" in err


def test_record_usage_errors_exit_2(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        main(["record"])
    assert e.value.code == 2
    capsys.readouterr()
    assert main(["record", "fixed_password", str(tmp_path), "-n", "0"]) == 2
    assert capsys.readouterr().err == "bpp-sim: -n must be at least 1\n"
    assert main(["record", "fixed_password", str(tmp_path), "--image-size", "8"]) == 2
    assert capsys.readouterr().err == "bpp-sim: --image-size must be between 16 and 512\n"


def test_record_goes_round_robin_over_the_styles_and_writes_each_into_the_metadata(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["record", "variable_password", str(tmp_path), "-n", "2", "--image-size", "16"]
    assert main([*argv, "--styles", "searcher,quick"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "style=searcher" in out[0] and "style=quick" in out[1]
    assert "styles searcher,quick" in out[-1]
    styles = []
    for path in discover([tmp_path]):
        with open_episode(path) as ep:
            styles.append(ep.metadata("bpp.episode")["style"])
    assert styles == ["searcher", "quick"]


def test_record_unknown_style_is_a_usage_error_naming_the_known_ones(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["record", "variable_password", str(tmp_path), "--styles", "steady,fast"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "'fast'" in err and "searcher (held out)" in err
    assert list(tmp_path.iterdir()) == []
