"""bpp-train's flags generated from TrainConfig (trainer/flags.py on data_schemas/cli_flags.py)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass

import pytest

from data_schemas.cli_flags import Flag, field_docs, range_problem, typed_values
from trainer.cli import FLAGS, parser
from trainer.core.config import PRESETS, TrainConfig
from trainer.flags import add_config_flags


def _actions() -> dict[str, argparse.Action]:
    return {s: a for a in parser()._actions for s in a.option_strings}


def test_the_design_flags_keep_their_names_and_dests() -> None:
    acts = _actions()
    dests = {
        "--method": "method",
        "--out": "out",
        "--preset": "preset",
        "--steps": "steps",
        "--batch-size": "batch_size",
        "--latency": "latency_s",
        "--resume": "resume",
        "--sidecars": "sidecar_dir",
        "--init-encoder": "encoder_init",
        "--layers": "n_layers",
        "--heads": "n_heads",
        "--history-horizon": "history_horizon_s",
    }
    assert {flag: acts[flag].dest for flag in dests} == dests


def test_field_types_give_choices_switches_and_repeatable_flags() -> None:
    acts = _actions()
    assert list(acts["--method"].choices or ()) == ["current", "naive", "ptp", "bpp", "oracle"]
    assert acts["--method"].required
    assert list(acts["--backbone"].choices or ()) == ["resnet10", "resnet18", "resnet34"]
    assert acts["--steps"].type is int and acts["--lr"].type is float
    # A True default gets --no-...; a False default is a plain switch; neither overrides
    # the preset unless given.
    assert "--no-global-cond" in acts
    assert "--no-freeze-encoder" not in acts
    base = ["ep", "--task", "t", "--method", "bpp", "--out", "r"]
    assert typed_values(parser().parse_args(base), FLAGS) == {"method": "bpp"}
    args = parser().parse_args([*base, "--cameras", "/a", "--camera", "/b", "--no-global-cond"])
    assert typed_values(args, FLAGS) == {
        "method": "bpp",
        "cameras": ("/a", "/b"),
        "global_cond": False,
    }


def test_overrides_hold_only_the_flags_typed_so_a_preset_value_typed_again_counts() -> None:
    """ "Unset" is a flag left out of the mapping, not a value: typing the preset's own
    --steps still marks it set (what a resume needs to take it over the saved run's)."""
    steps = str(PRESETS["small"].steps)
    args = parser().parse_args(
        ["ep", "--task", "t", "--method", "bpp", "--out", "r", "--steps", steps]
    )
    assert typed_values(args, FLAGS) == {"method": "bpp", "steps": PRESETS["small"].steps}


def test_config_ranges_are_checked_with_the_flag_names() -> None:
    cfg = PRESETS["small"]
    assert range_problem(TrainConfig, cfg, FLAGS) is None
    assert range_problem(TrainConfig, cfg.replace(steps=0), FLAGS) == "--steps must be at least 1"
    assert range_problem(TrainConfig, cfg.replace(val_episodes=-1), FLAGS) == (
        "--val-episodes must not be negative"
    )


def test_help_is_the_field_doc() -> None:
    docs = field_docs(TrainConfig)
    assert docs["steps"] == "Training steps (optimizer updates)."
    # the default preset's value, and the other presets' where they differ, end the help
    assert _actions()["--steps"].help == f"{docs['steps']} (default 8000; --preset paper 100000)"
    assert docs["latency_s"].startswith("Keyframe detection latency Delta for training, seconds")


def test_a_field_type_without_a_flag_is_refused() -> None:
    @dataclass(frozen=True)
    class Cfg:
        #: A mapping has no flag.
        table: dict[str, int]

    with pytest.raises(TypeError, match=r"Cfg\.table"):
        add_config_flags(argparse.ArgumentParser(), Cfg, [Flag("table")])


def test_help_speaks_in_flags_and_defaults_not_python_names() -> None:
    from data_schemas.cli_flags import user_help
    from trainer.flags import listed_presets, preset_note

    options = {"history_window": "--history-window"}
    assert user_help("None: sized per `history_window` (`data`).", options) == (
        "Default: sized per --history-window (`data`)."
    )
    assert list(listed_presets(PRESETS)) == ["paper", "small", "medium"]  # cpu is an alias
    note = preset_note("image_size", PRESETS, "small")
    assert note == " (default 32; --preset paper 224, medium 96)"
    assert preset_note("global_cond", PRESETS, "small") == " (default on)"
    assert preset_note("latency_s", PRESETS, "small") == ""  # unset: the doc says what that means
