"""`bpp-sim list` and `bpp-sim record`."""

from __future__ import annotations

from pathlib import Path

import pytest

from data_schemas.readers import discover
from sim.cli import main


def test_list_prints_every_task_with_its_signal(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["list"]) == 0
    out = capsys.readouterr().out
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


def test_record_usage_errors_exit_2(tmp_path: Path) -> None:
    with pytest.raises(SystemExit) as e:
        main(["record"])
    assert e.value.code == 2
    assert main(["record", "fixed_password", str(tmp_path), "-n", "0"]) == 2
