"""The one flag generator (data_schemas/cli_flags.py): the annotation -> argparse mapping,
flag specs, shared flags, ranges and partial (typed-only) values."""

from __future__ import annotations

import argparse
import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import pytest

from data_schemas.cli_flags import (
    Bounds,
    Flag,
    add_flags,
    as_flag,
    command_parser,
    default_note,
    field_docs,
    flag,
    flag_kwargs,
    flag_set,
    flags_of,
    from_namespace,
    namespace_values,
    parse_command,
    parser_default,
    range_problem,
    shared,
    typed_values,
    values_for,
)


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


# ---------------------------------------------------------------- the generator


@flag_set
class _Source:
    """A flag group declared once (like the backend settings)."""

    #: model name (default: the backend's)
    model: str = flag("")
    #: longest image side, px
    side: int | None = flag(None, metavar="PX", ge=16, error="{flag} {value}: too small")


@flag_set
class _Cmd:
    """A command's flags: every way a flag can be spelled."""

    #: episodes
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: how many
    n: int = flag(1, name="-", short="-n", ge=1)
    #: quiet
    quiet: bool = flag(False, short="-q")
    #: cameras
    cameras: tuple[str, ...] = flag((), metavar="TOPIC", aliases=("--camera",))
    #: mode
    mode: Literal["a", "b"] = flag("a")
    #: required thing
    dest: Path = flag(Path(), required=True, metavar="DIR")
    #: probability
    p: float = flag(0.0, ge=0, le=1, error="{flag} must be a probability, got {value}")
    #: the model of this command
    model: str = shared(_Source, "model")
    side: int | None = shared(_Source, "side")
    #: extra data
    data: tuple[Path, ...] | None = flag(None, nargs="*", metavar="D", group="extra")


def _cmd_parser() -> argparse.ArgumentParser:
    p = command_parser("cmd", version=False)
    add_flags(p, _Cmd, groups={"extra": "the extra group"})
    return p


def test_the_generator_spells_positionals_short_options_aliases_and_groups() -> None:
    p = _cmd_parser()
    argv = ["a", "b", "-n", "3", "-q", "--cameras", "/x", "--camera", "/y", "--dest", "o"]
    f = from_namespace(_Cmd, p.parse_args([*argv, "--data", "d1", "d2"]))
    assert f == _Cmd(
        paths=(Path("a"), Path("b")),
        n=3,
        quiet=True,
        cameras=("/x", "/y"),
        dest=Path("o"),
        data=(Path("d1"), Path("d2")),
    )
    assert from_namespace(_Cmd, p.parse_args(["a", "--dest", "o"])).data is None
    text = " ".join(p.format_help().split())
    assert "extra: the extra group --data [D ...] extra data" in text
    assert "-n N how many" in text and "-q, --quiet quiet" in text
    with pytest.raises(SystemExit):  # --dest is required, --mode has choices
        p.parse_args(["a", "--mode", "c", "--dest", "o"])


def test_a_shared_flag_keeps_its_source_spelling_and_range_and_may_word_its_help() -> None:
    acts = {a.dest: a for a in _cmd_parser()._actions}
    assert acts["model"].help == "the model of this command"  # its own comment wins
    assert acts["side"].help == "longest image side, px"  # the source's
    assert acts["side"].metavar == "PX" and acts["side"].type is int
    f = _Cmd(dest=Path("o"), model="m", side=32)
    assert values_for(_Source, f) == _Source(model="m", side=32)
    assert range_problem(_Cmd, dataclasses.replace(f, side=8)) == "--side 8: too small"


@pytest.mark.parametrize(
    ("rule", "value", "error"),
    [
        (Bounds(ge=1), 0, "--x must be at least 1"),
        (Bounds(ge=0), -1, "--x must not be negative"),
        (Bounds(gt=0), 0.0, "--x must be positive"),
        (Bounds(gt=0), math.nan, "--x must be positive"),
        (Bounds(ge=16, le=512), 513, "--x must be between 16 and 512"),
        (Bounds(ge=0, finite=True, error="{flag} finite >= 0, got {value}"), math.inf, None),
    ],
)
def test_bounds_word_their_one_line_error(rule: Bounds, value: float, error: str | None) -> None:
    expected = error if error is not None else f"--x finite >= 0, got {value}"
    assert rule.problem("--x", value) == expected
    assert rule.problem("--x", 16 if rule.ge == 16 else 1) is None


def test_range_problem_names_the_first_value_out_of_range_by_its_flag() -> None:
    f = _Cmd(dest=Path("o"))
    assert range_problem(_Cmd, f) is None
    assert range_problem(_Cmd, dataclasses.replace(f, n=0)) == "-n must be at least 1"
    bad_p = dataclasses.replace(f, p=1.5, side=8)
    assert range_problem(_Cmd, bad_p) == "--p must be a probability, got 1.5"
    assert range_problem(_Cmd, dataclasses.replace(f, p=1.0)) is None


def test_partial_flags_leave_what_was_not_typed_out_of_the_values() -> None:
    @dataclass(frozen=True)
    class Cfg:
        #: Steps.
        steps: int = field(default=10, metadata=as_flag(ge=1))
        #: On.
        on: bool = True

    specs = [Flag("steps"), Flag("on")]
    p = argparse.ArgumentParser()
    add_flags(p, Cfg, specs, partial=True, note=default_note(Cfg))
    assert typed_values(p.parse_args([]), specs) == {}
    assert typed_values(p.parse_args(["--steps", "10", "--no-on"]), specs) == {
        "steps": 10,
        "on": False,
    }
    assert {a.dest: a.help for a in p._actions}["steps"] == "Steps. (default 10)"
    assert range_problem(Cfg, {"steps": 0}, specs) == "--steps must be at least 1"
    assert range_problem(Cfg, {}, specs) is None  # unset is not out of range


def test_a_field_that_is_not_a_flag_is_refused_naming_it() -> None:
    @dataclass(frozen=True)
    class Loose:
        x: int = 0

    with pytest.raises(TypeError, match=r"^Loose\.x: not a flag"):
        flags_of(Loose)


def test_parse_command_gives_the_flags_and_the_first_range_error() -> None:
    flags, problem = parse_command(_cmd_parser(), _Cmd, ["ep.mcap", "--dest", "o", "-n", "3"])
    assert flags.n == 3 and flags.paths == (Path("ep.mcap"),) and problem is None
    flags, problem = parse_command(_cmd_parser(), _Cmd, ["ep.mcap", "--dest", "o", "--p", "2"])
    assert flags.p == 2.0
    assert problem == "--p must be a probability, got 2.0"
