"""Command-line flags generated from a config dataclass, so a config field is one line.

Each flag's help is the field's `#:` comment, its type, choices and action the field's
annotation as `data_schemas.cli_flags` maps them (`Literal` choices, `X | None` as `X`,
`tuple[str, ...]` repeatable, a `bool` that defaults to False a switch and one that defaults
to True `--no-...` too). Every generated flag defaults to None ("not given"), so the preset's
value stands unless the flag is passed (`make_config` ignores None overrides). The help says
that value in words (`preset_note`: the default preset's, and the others' where they
differ), names other fields by their flags, and reads a doc's "None: ..." sentence (what an
unset field means) as "Default: ..." (`user_help`).
"""

from __future__ import annotations

import argparse
import dataclasses
import re
from collections.abc import Mapping, Sequence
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


def option(f: Flag) -> str:
    """The flag's option string (`--field-name` unless it has its own)."""
    return f.name or "--" + f.field.replace("_", "-")


def default_words(value: Any) -> str | None:
    """A default as a user reads it; None where there is nothing to show (an unset field,
    whose doc says what that means, or an empty list)."""
    if value is None or value == ():
        return None
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def listed_presets(presets: Mapping[str, Any]) -> dict[str, Any]:
    """`presets` less the aliases (a preset equal to an earlier one but for its name)."""
    out: dict[str, Any] = {}
    for name, cfg in presets.items():
        if not any(cfg == other.replace(preset=name) for other in out.values()):
            out[name] = cfg
    return out


def preset_note(field: str, presets: Mapping[str, Any], default: str) -> str:
    """` (default X; --preset paper Y)`: the value `default`'s preset gives `field`, and
    the other presets' where they differ ("" when the default preset leaves it unset)."""
    base = default_words(getattr(presets[default], field))
    if base is None:
        return ""
    others = [
        f"{name} {words}"
        for name, cfg in listed_presets(presets).items()
        if name != default and (words := default_words(getattr(cfg, field))) != base
    ]
    return f" (default {base}" + (f"; --preset {', '.join(others)}" if others else "") + ")"


def preset_summary(presets: Mapping[str, Any], flags: Sequence[Flag], default: str) -> str:
    """What each preset sets, for `--preset`'s help: the default preset's values of every
    field a preset changes, then each other preset's differences from it, by flag (other
    fields by name); aliases are named as such."""
    listed = listed_presets(presets)
    base = listed[default]
    fields = [f.name for f in dataclasses.fields(base) if f.name != "preset"]
    varies = [n for n in fields if len({repr(getattr(c, n)) for c in listed.values()}) > 1]
    options = {f.field: option(f) for f in flags}

    def values(cfg: Any, names: Sequence[str]) -> str:
        return ", ".join(
            f"{options.get(n, n.replace('_', ' '))} {default_words(getattr(cfg, n))}" for n in names
        )

    parts = [f"{default} (the default): {values(base, varies)}"]
    for name, cfg in listed.items():
        if name != default:
            changed = [n for n in varies if getattr(cfg, n) != getattr(base, n)]
            parts.append(f"{name}: {default} with {values(cfg, changed)}")
    for name, cfg in presets.items():
        if name not in listed:
            real = next(m for m, c in listed.items() if cfg == c.replace(preset=name))
            parts.append(f"{name}: another name for {real}")
    return "; ".join(parts)


def user_help(doc: str, options: Mapping[str, str]) -> str:
    """A field doc as flag help: `field` names become their flags (`options`: field ->
    option string), and a "None: ..." sentence (what an unset field means) reads
    "Default: ..."; Python's words stay out of user text."""
    text = re.sub(r"`(\w+)`", lambda m: options.get(m[1], m[0]), doc)
    return re.sub(r"\bNone: ", "Default: ", text)


def add_config_flags(
    p: argparse.ArgumentParser,
    cls: type,
    flags: Sequence[Flag],
    presets: Mapping[str, Any] | None = None,
    default_preset: str = "",
) -> None:
    """Add one flag per entry of `flags` for the fields of dataclass `cls` (dest: the field
    name). With `presets` (name -> instance of `cls`), each help ends with the value the
    `default_preset` gives the field and the other presets' where they differ. Raises
    TypeError for a field type it cannot map (say what it should be)."""
    hints = get_type_hints(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    docs = field_docs(cls)
    options = {f.field: option(f) for f in flags}
    for f in flags:
        kw = flag_kwargs(hints[f.field], defaults[f.field], f"{cls.__name__}.{f.field}")
        text = user_help(docs[f.field], options)
        if presets is not None and not f.required and "default" not in text.lower():
            text += preset_note(f.field, presets, default_preset)
        kw |= {"dest": f.field, "default": None, "help": text.replace("%", "%%") or None}
        if f.metavar is not None:
            kw["metavar"] = f.metavar
        if f.required:
            kw["required"] = True
        p.add_argument(option(f), *f.aliases, **kw)


def config_overrides(args: argparse.Namespace, flags: Sequence[Flag]) -> dict[str, Any]:
    """The values of `flags` in `args` by field name (None: not given); repeated flags of
    tuple fields as tuples."""
    return namespace_values(args, (f.field for f in flags))
