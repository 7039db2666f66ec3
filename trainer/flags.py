"""Command-line flags generated from a config dataclass, so a config field is one line.

Each flag's help is the field's `#:` comment, its type, choices and action the field's
annotation as `data_schemas.cli_flags` maps them (`Literal` choices, `X | None` as `X`,
`tuple[str, ...]` repeatable, a `bool` that defaults to False a switch and one that defaults
to True `--no-...` too). Every generated flag defaults to None ("not given"), so the preset's
value stands unless the flag is passed (`make_config` ignores None overrides).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, get_type_hints

from data_schemas.cli_flags import field_docs, flag_kwargs, namespace_values


@dataclass(frozen=True)
class Flag:
    """How config field `field` appears on the command line."""

    field: str
    #: The option string; "" is `--field-name`.
    name: str = ""
    metavar: str | None = None
    required: bool = False
    #: More option strings for the same flag (`--camera` beside `--cameras`).
    aliases: tuple[str, ...] = ()


def add_config_flags(p: argparse.ArgumentParser, cls: type, flags: Sequence[Flag]) -> None:
    """Add one flag per entry of `flags` for the fields of dataclass `cls` (dest: the field
    name). Raises TypeError for a field type it cannot map (say what it should be)."""
    hints = get_type_hints(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    docs = field_docs(cls)
    for f in flags:
        kw = flag_kwargs(hints[f.field], defaults[f.field], f"{cls.__name__}.{f.field}")
        kw |= {"dest": f.field, "default": None, "help": docs[f.field].replace("%", "%%") or None}
        if f.metavar is not None:
            kw["metavar"] = f.metavar
        if f.required:
            kw["required"] = True
        p.add_argument(f.name or "--" + f.field.replace("_", "-"), *f.aliases, **kw)


def config_overrides(args: argparse.Namespace, flags: Sequence[Flag]) -> dict[str, Any]:
    """The values of `flags` in `args` by field name (None: not given); repeated flags of
    tuple fields as tuples."""
    return namespace_values(args, (f.field for f in flags))
