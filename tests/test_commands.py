"""What every command says about itself: `--help` of each command and subcommand gives each
flag a help text with no Python `None` in it, `--version` works on all six entry points,
and `--help` imports none of the heavy libraries (what keeps it at about a second)."""

from __future__ import annotations

import argparse
import contextlib
import io
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.cli_startup import COMMANDS, HEAVY

#: The six console scripts of pyproject.toml.
SCRIPTS = ("bpp-label", "bpp-view", "bpp-train", "bpp-eval", "bpp-sim", "bpp-distill")


def _help(module: str, argv: tuple[str, ...]) -> str:
    main = __import__(module, fromlist=["main"]).main
    out = io.StringIO()
    with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as done:
        main([*argv, "--help"])
    assert done.value.code == 0
    return out.getvalue()


@pytest.mark.parametrize(("name", "module", "argv"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_help_has_no_python_none(name: str, module: str, argv: tuple[str, ...]) -> None:
    text = _help(module, argv)
    assert text.startswith(f"usage: {name}")
    assert "None" not in text, [line for line in text.splitlines() if "None" in line]


def _parsers() -> list[tuple[str, argparse.ArgumentParser]]:
    from labeler import cli as label
    from labeler import export_cli, score_cli
    from sim import cli as sim
    from trainer import cli as train
    from trainer import distill_cli, eval_cli
    from viewer import cli as view

    out = [
        ("bpp-label", label.build_parser()),
        ("bpp-label export", export_cli.build_parser()),
        ("bpp-label score", score_cli.build_parser()),
        ("bpp-view", view.build_parser()),
        ("bpp-train", train.parser()),
        ("bpp-eval", eval_cli.parser()),
        ("bpp-distill", distill_cli.build_parser()),
    ]
    top = sim._parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    out += [("bpp-sim", top), *((f"bpp-sim {n}", p) for n, p in sub.choices.items())]
    return out


def test_every_flag_of_every_command_has_help() -> None:
    missing = [
        f"{name} {a.option_strings or a.dest}"
        for name, p in _parsers()
        for a in p._actions
        if not isinstance(a, argparse._SubParsersAction) and not a.help
    ]
    assert missing == []


def test_train_help_names_the_default_preset_and_what_each_preset_sets() -> None:
    text = " ".join(_help("trainer.cli", ()).split())
    assert "small (the default): --image-size 32," in text
    assert "paper: small with --image-size 224," in text and "cpu: another name for small" in text
    steps = "--steps STEPS Training steps (optimizer updates)."
    assert f"{steps} (default 8000; --preset paper 100000)" in text


def test_label_usage_names_its_subcommands_and_sim_record_lists_the_tasks() -> None:
    usage = _help("labeler.cli", ()).split("\n\n")[0]
    assert "bpp-label export" in usage and "bpp-label score" in usage
    record = " ".join(_help("sim.cli", ("record",)).split())
    for task in ("drawer_search", "fixed_password", "variable_password", "ingredient_insertion"):
        assert task in record
    view = " ".join(_help("viewer.cli", ()).split())
    for fmt in ("MCAP", "ROS 1 bags", "ROS 2 bag folders", "ALOHA HDF5", "LeRobot"):
        assert fmt in view


def _script(name: str) -> Path:
    path = Path(sys.executable).with_name(name)
    if not path.exists():
        pytest.skip(f"{name} is not installed in this environment (pip install -e .)")
    return path


def test_version_on_all_six_commands() -> None:
    from data_schemas.cli_flags import package_version

    for name in SCRIPTS:
        done = subprocess.run(
            [str(_script(name)), "--version"], capture_output=True, text=True, timeout=120
        )
        assert done.returncode == 0, done.stderr
        assert done.stdout.strip() == f"{name} {package_version()}"


_PROBE = """
import sys
from {module} import main
try:
    main({argv!r})
except SystemExit:
    pass
print(",".join(m for m in {heavy!r} if m in sys.modules))
"""


@pytest.mark.parametrize(("name", "module", "argv"), COMMANDS, ids=[c[0] for c in COMMANDS])
def test_help_imports_no_heavy_library(name: str, module: str, argv: tuple[str, ...]) -> None:
    code = _PROBE.format(module=module, argv=[*argv, "--help"], heavy=HEAVY)
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    heavy = done.stdout.splitlines()[-1]  # the probe's line: heavy modules loaded, if any
    assert heavy == "", f"{name} --help imported {heavy}"
