"""Command-line flags generated from a config dataclass, so a config field is one line.

Each flag's help is the field's `#:` comment, its type the field's annotation: `Literal`
choices become `choices`, `X | None` is `X`, `tuple[str, ...]` is a repeatable flag, a
`bool` that defaults to False is a switch and one that defaults to True gets `--no-...`.
Every generated flag defaults to None ("not given"), so the preset's value stands unless the
flag is passed (`make_config` ignores None overrides).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import textwrap
import types
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints


@dataclass(frozen=True)
class Flag:
    """How config field `field` appears on the command line."""

    field: str
    #: The option string; "" is `--field-name`.
    name: str = ""
    metavar: str | None = None
    required: bool = False


def field_docs(cls: type) -> dict[str, str]:
    """The `#:` comment lines above each field of dataclass `cls`, joined with spaces."""
    src = textwrap.dedent(inspect.getsource(cls))
    lines = src.splitlines()
    body = ast.parse(src).body[0]
    assert isinstance(body, ast.ClassDef)
    docs: dict[str, str] = {}
    for node in body.body:
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name):
            i, doc = node.lineno - 2, list[str]()
            while i >= 0 and lines[i].strip().startswith("#:"):
                doc.insert(0, lines[i].strip()[2:].strip())
                i -= 1
            docs[node.target.id] = " ".join(doc)
    return docs


def _unwrap_optional(tp: Any) -> Any:
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def add_config_flags(p: argparse.ArgumentParser, cls: type, flags: Sequence[Flag]) -> None:
    """Add one flag per entry of `flags` for the fields of dataclass `cls` (dest: the field
    name). Raises TypeError for a field type it cannot map (say what it should be)."""
    hints = get_type_hints(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    docs = field_docs(cls)
    for f in flags:
        tp = _unwrap_optional(hints[f.field])
        kw: dict[str, Any] = {
            "dest": f.field,
            "default": None,
            "help": docs[f.field].replace("%", "%%") or None,
        }
        if f.metavar is not None:
            kw["metavar"] = f.metavar
        if f.required:
            kw["required"] = True
        if tp is bool:
            on = defaults[f.field] is True
            kw["action"] = argparse.BooleanOptionalAction if on else "store_true"
        elif get_origin(tp) is Literal:
            kw["choices"] = list(get_args(tp))
        elif get_origin(tp) is tuple and get_args(tp) == (str, ...):
            kw["action"] = "append"
        elif tp in (int, float):
            kw["type"] = tp
        elif tp is not str:
            raise TypeError(f"{cls.__name__}.{f.field}: no flag for type {tp!r}")
        p.add_argument(f.name or "--" + f.field.replace("_", "-"), **kw)


def config_overrides(args: argparse.Namespace, flags: Sequence[Flag]) -> dict[str, Any]:
    """The values of `flags` in `args` by field name (None: not given); repeated flags of
    tuple fields as tuples."""
    out: dict[str, Any] = {}
    for f in flags:
        v = getattr(args, f.field)
        out[f.field] = tuple(v) if isinstance(v, list) else v
    return out
