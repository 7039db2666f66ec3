"""The shared annotation -> argparse mapping (data_schemas/cli_flags.py) both flag
generators use."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import pytest

from data_schemas.cli_flags import field_docs, flag_kwargs, namespace_values, parser_default


def test_annotations_map_to_argparse_keywords() -> None:
    assert flag_kwargs(Literal["a", "b"], "a", "C.mode") == {"choices": ("a", "b")}
    assert flag_kwargs(Literal["a", "b"] | None, None, "C.mode") == {"choices": ("a", "b")}
    assert flag_kwargs(int | None, None, "C.n") == {"type": int}
    assert flag_kwargs(float, 0.0, "C.x") == {"type": float}
    assert flag_kwargs(Path | None, None, "C.out") == {"type": Path}
    assert flag_kwargs(str, "", "C.name") == {}
    assert flag_kwargs(tuple[str, ...], (), "C.camera") == {"action": "append"}
    assert flag_kwargs(tuple[int, ...], (), "C.ids") == {"action": "append", "type": int}


def test_a_bool_that_defaults_to_true_gets_a_no_flag() -> None:
    assert flag_kwargs(bool, False, "C.on") == {"action": "store_true"}
    on = flag_kwargs(bool | None, True, "C.on")
    assert on == {"action": argparse.BooleanOptionalAction}
    p = argparse.ArgumentParser()
    p.add_argument("--global-cond", default=None, **on)
    assert p.parse_args(["--no-global-cond"]).global_cond is False
    assert p.parse_args([]).global_cond is None


@pytest.mark.parametrize(
    "hint", [dict[str, int], int | str, tuple[str, int], tuple[dict[str, int], ...], list[str]]
)
def test_an_annotation_without_a_flag_is_refused_naming_the_field(hint: object) -> None:
    with pytest.raises(TypeError, match=r"^Cfg\.table: no flag for type"):
        flag_kwargs(hint, None, "Cfg.table")


def test_repeated_flags_come_back_as_tuples() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--camera", action="append", default=parser_default(()))
    p.add_argument("--rate", type=float, default=None)
    ns = p.parse_args(["--camera", "/a", "--camera", "/b"])
    assert namespace_values(ns, ["camera", "rate"]) == {"camera": ("/a", "/b"), "rate": None}
    # The default list is copied by argparse, so a second parse starts empty again.
    assert namespace_values(p.parse_args([]), ["camera"]) == {"camera": ()}


def test_field_docs_join_the_comment_lines_above_each_field() -> None:
    @dataclass
    class Cfg:
        #: Training steps
        #: (optimizer updates).
        steps: int = 1
        undocumented: int = 0

    assert field_docs(Cfg) == {"steps": "Training steps (optimizer updates).", "undocumented": ""}
