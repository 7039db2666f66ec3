"""Command-line flags from dataclass fields: the generic part, shared by the labeler's and
the trainer's flag generators (`labeler/flags.py`, `trainer/flags.py`).

It lives in data_schemas, the lowest layer, because both of those layers import it and
neither may import the other (tests/test_layers.py); it holds no project knowledge, only
the mapping from a field's annotation to argparse keywords, the `#:` field docs, and the
way back from a parsed Namespace. Each generator keeps its own choices on top of it (flag
names, help texts, defaults, positionals). A new field type is one branch of `flag_kwargs`.

The mapping (`X | None` is read as `X`): `bool` is a switch, `--no-...` too when it
defaults to True; `Literal[...]` gives the choices; `tuple[X, ...]` is a repeatable flag;
`int`, `float` and `Path` are the argument's type; `str` is taken as given.
"""

from __future__ import annotations

import argparse
import ast
import inspect
import sys
import textwrap
import types
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin

#: Annotations whose values argparse converts with the type itself (str needs no type).
SCALARS: tuple[type, ...] = (int, float, Path)


def unwrap_optional(tp: Any) -> Any:
    """`X` for `X | None` (or `Optional[X]`), else `tp` unchanged."""
    if get_origin(tp) in (Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        if len(args) == 1:
            return args[0]
    return tp


def flag_kwargs(hint: Any, default: Any, where: str) -> dict[str, Any]:
    """The argparse keywords (action, type, choices) for a field annotated `hint` with
    dataclass default `default`; `where` ("Cls.field") names the field in the TypeError
    raised for an annotation that has no flag."""
    tp = unwrap_optional(hint)
    if tp is bool:
        return {"action": argparse.BooleanOptionalAction if default is True else "store_true"}
    if get_origin(tp) is Literal:
        return {"choices": get_args(tp)}
    if get_origin(tp) is tuple:
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis and (args[0] is str or args[0] in SCALARS):
            return {"action": "append"} | ({} if args[0] is str else {"type": args[0]})
    elif tp in SCALARS:
        return {"type": tp}
    elif tp is str:
        return {}
    raise TypeError(f"{where}: no flag for type {tp!r}")


def parser_default(default: Any) -> Any:
    """A dataclass default as the argparse default: a tuple as a list, since a repeatable
    flag appends to (a copy of) its default."""
    return list(default) if isinstance(default, tuple) else default


def namespace_values(ns: argparse.Namespace, names: Iterable[str]) -> dict[str, Any]:
    """The parsed values of `names` (dests) in `ns`, repeated flags' lists as tuples."""
    values = {name: getattr(ns, name) for name in names}
    return {k: tuple(v) if isinstance(v, list) else v for k, v in values.items()}


def field_docs(cls: type) -> dict[str, str]:
    """The `#:` comment lines above each field of dataclass `cls`, joined with spaces ("" for
    a field without one)."""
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


def package_version() -> str:
    """The installed bpp distribution's version (its package metadata)."""
    import importlib.metadata

    try:
        return importlib.metadata.version("bpp")
    except importlib.metadata.PackageNotFoundError:
        return "unknown (not installed: pip install -e .)"


class _Version(argparse.Action):
    """`--version`: prints `PROG VERSION` and exits; the metadata is read only when asked."""

    def __init__(self, option_strings: list[str], dest: str, **kw: Any) -> None:
        kw.setdefault("help", "print the version and exit")
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kw)

    def __call__(self, parser: argparse.ArgumentParser, *_args: Any, **_kw: Any) -> None:
        print(f"{parser.prog} {package_version()}", file=sys.stdout)
        parser.exit()


def add_version(p: argparse.ArgumentParser) -> None:
    """Give `p` a `--version` flag (every command has one)."""
    p.add_argument("--version", action=_Version)
