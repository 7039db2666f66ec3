"""Command-line flags generated from frozen dataclasses: the one generator every command's
parser is built with (`bpp-label` and its `export`/`score`, `bpp-sim`, `bpp-view`,
`bpp-train`, `bpp-eval`, `bpp-distill`).

It lives in data_schemas, the lowest layer, because every other layer builds its parser with
it (tests/test_layers.py); it holds no project knowledge. A flag is one dataclass field:

- its help is the field's `#:` comment (`field_docs`), always;
- its type, choices and action come from the annotation (`flag_kwargs`; `X | None` is read
  as `X`): `bool` is a switch, `--no-...` too when it defaults to True; `Literal[...]`
  gives the choices; `tuple[X, ...]` is a repeatable flag (or `nargs` of X); `int`,
  `float` and `Path` are the argument's type; `str` is taken as given;
- how it is spelled (option string, short option, aliases, metavar, positional, required,
  an argument group) is a `Flag` spec: in the field's metadata for a dataclass that is a
  command's flags (`flag(...)`), or listed beside a config that is more than its flags
  (bpp-train's `TrainConfig`);
- its range is declared on the field (`flag(..., ge=1)`, or `as_flag(...)` as metadata) and
  checked after parsing by `range_problem`, which gives the same one-line error for every
  command;
- a field declared once and used by several commands (the backend settings, the distilled
  detector's settings) is placed with `shared(Source, "name")`: the default, doc, spelling
  and range are the source's; a `#:` comment of its own replaces the help only.

Parsed values come back as the dataclass (`from_namespace`), or, for flags that default to
"unset" (`partial=True`), as a partial mapping holding only the flags the user typed
(`typed_values`), so a preset or a saved run applies exactly those.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import math
import re
import sys
import textwrap
import types
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, cast, dataclass_transform, get_args, get_origin
from typing import get_type_hints as _type_hints

T = TypeVar("T")

#: Annotations whose values argparse converts with the type itself (str needs no type).
SCALARS: tuple[type, ...] = (int, float, Path)


# ---------------------------------------------------------------- declarations


@dataclass(frozen=True)
class Bounds:
    """The range of a number flag: each bound that is set must hold (NaN never does).

    `error` is the one-line message, `{flag}` and `{value}` filled in; "" words it from the
    bounds ("--steps must be at least 1", "--videos must not be negative")."""

    ge: float | None = None
    gt: float | None = None
    le: float | None = None
    lt: float | None = None
    #: Also refuse infinities.
    finite: bool = False
    error: str = ""

    def holds(self, value: float) -> bool:
        if math.isnan(value) or (self.finite and not math.isfinite(value)):
            return False
        return (
            (self.ge is None or value >= self.ge)
            and (self.gt is None or value > self.gt)
            and (self.le is None or value <= self.le)
            and (self.lt is None or value < self.lt)
        )

    def words(self) -> str:
        """What the bounds ask, as the end of a sentence about the flag."""
        if self.ge is not None and self.le is not None:
            return f"must be between {self.ge:g} and {self.le:g}"
        if self.ge == 0:
            return "must not be negative"
        if self.ge is not None:
            return f"must be at least {self.ge:g}"
        if self.gt == 0:
            return "must be positive"
        parts = [f"{op} {v:g}" for op, v in ((">", self.gt), ("<=", self.le), ("<", self.lt)) if v]
        return "must be " + " and ".join(parts)

    def problem(self, option: str, value: float) -> str | None:
        """The one-line error for `value` of the flag `option`, None if it is in range."""
        if self.holds(value):
            return None
        template = self.error or "{flag} " + self.words()
        return template.format(flag=option, value=value)


@dataclass(frozen=True)
class Flag:
    """How dataclass field `field` appears on the command line."""

    field: str = ""
    #: The option string; "" is `--field-name`.
    name: str = ""
    #: A short option beside it (`-q`); with `name` "-": the short option alone (`-n`).
    short: str | None = None
    #: More option strings for the same flag (`--camera` beside `--cameras`).
    aliases: tuple[str, ...] = ()
    metavar: str | None = None
    #: Choices of a field that is not a `Literal` (a list defined elsewhere).
    choices: tuple[str, ...] | None = None
    required: bool = False
    #: A positional argument (`nargs`: "+", "*", or None for exactly one).
    positional: bool = False
    nargs: str | None = None
    #: Title of the argument group the flag is listed under (None: the command's options).
    group: str | None = None

    @property
    def option(self) -> str:
        """The flag's option string as a user types it (positionals: the metavar)."""
        if self.positional:
            return self.metavar or self.field
        if self.name == "-" and self.short:
            return self.short
        return self.name or "--" + self.field.replace("_", "-")

    def option_strings(self) -> list[str]:
        if self.name == "-" and self.short:
            return [self.short, *self.aliases]
        return [s for s in (self.short, self.option) if s] + list(self.aliases)


def as_flag(metavar: str | None = None, **kw: Any) -> dict[str, Any]:
    """Field metadata for a config field that is also a flag (for `dataclasses.field`): its
    range (`Bounds` keywords) and, with `metavar`, how its value is named in the help."""
    meta: dict[str, Any] = {"bounds": Bounds(**kw)} if kw else {}
    return meta | ({"flag": Flag(metavar=metavar)} if metavar is not None else {})


def flag(
    default: Any = None,
    *,
    name: str = "",
    short: str | None = None,
    aliases: tuple[str, ...] = (),
    metavar: str | None = None,
    choices: Sequence[str] | None = None,
    required: bool = False,
    positional: bool = False,
    nargs: str | None = None,
    group: str | None = None,
    ge: float | None = None,
    gt: float | None = None,
    le: float | None = None,
    lt: float | None = None,
    finite: bool = False,
    error: str = "",
) -> Any:
    """A dataclass field that is one command-line flag (its help: the `#:` comment above)."""
    spec = Flag(
        name=name,
        short=short,
        aliases=aliases,
        metavar=metavar,
        choices=tuple(choices) if choices is not None else None,
        required=required,
        positional=positional,
        nargs=nargs,
        group=group,
    )
    meta: dict[str, Any] = {"flag": spec}
    if any(v is not None for v in (ge, gt, le, lt)) or finite or error:
        meta |= as_flag(ge=ge, gt=gt, le=le, lt=lt, finite=finite, error=error)
    return field(default=default, metadata=meta)


def shared(source: type, name: str) -> Any:
    """A field declared once in dataclass `source` (its field `name`) and placed in another
    command's flags: the same default, spelling, range and help (unless the field has a `#:`
    comment of its own)."""
    src = {f.name: f for f in dataclasses.fields(source)}[name]
    meta = dict(src.metadata) | {"shared": (source, name)}
    meta.setdefault("flag", Flag())
    return field(default=src.default, metadata=meta)


# `flag` and `shared` are not listed as field specifiers: a type checker then reads their
# result as the field's default, which every flag has (a specifier's default would have to be
# passed by keyword to count).
@dataclass_transform(frozen_default=True, field_specifiers=(field,))
def flag_set(cls: type[T]) -> type[T]:
    """A frozen dataclass whose fields are a command's flags (made with `flag`/`shared`)."""
    return dataclass(frozen=True)(cls)


# ---------------------------------------------------------------- annotation -> argparse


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
        choices = get_args(tp)
        # Literal ints (a stride, a size) are typed as ints, so "8" is the choice 8.
        typed = {"type": int} if all(type(c) is int for c in choices) else {}
        return {"choices": choices} | typed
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
    """The parsed values of `names` (dests) in `ns`, repeated flags' lists as tuples; a name
    missing from `ns` (a flag that defaults to unset and was not typed) is left out."""
    values = {name: getattr(ns, name) for name in names if hasattr(ns, name)}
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


def user_help(doc: str, options: Mapping[str, str]) -> str:
    """A field doc as flag help: `field` names become their flags (`options`: field ->
    option string), and a "None: ..." sentence (what an unset field means) reads
    "Default: ..."; Python's words stay out of user text."""
    text = re.sub(r"`(\w+)`", lambda m: options.get(m[1], m[0]), doc)
    return re.sub(r"\bNone: ", "Default: ", text)


def default_words(value: Any) -> str | None:
    """A default as a user reads it; None where there is nothing to show (an unset field,
    whose doc says what that means, or an empty value)."""
    if value is None or value == () or value == "":
        return None
    if isinstance(value, bool):
        return "on" if value else "off"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


# ---------------------------------------------------------------- the generator


def flags_of(cls: type) -> tuple[Flag, ...]:
    """The `Flag` spec of every field of the flags dataclass `cls`, in field order."""
    out = []
    for f in dataclasses.fields(cls):
        spec = f.metadata.get("flag")
        if spec is None:
            raise TypeError(f"{cls.__name__}.{f.name}: not a flag; declare it with flag(...)")
        out.append(dataclasses.replace(spec, field=f.name))
    return tuple(out)


def _docs(cls: type) -> dict[str, str]:
    """Each field's help: its own `#:` comment, else its shared source's."""
    docs = field_docs(cls)
    for f in dataclasses.fields(cls):
        if not docs.get(f.name) and "shared" in f.metadata:
            source, name = f.metadata["shared"]
            docs[f.name] = _docs(source)[name]
    return docs


def _fill(text: str, fill: Mapping[str, str]) -> str:
    for key, value in fill.items():
        text = text.replace("{" + key + "}", value)
    return text


def add_flags(
    p: argparse.ArgumentParser,
    cls: type,
    flags: Sequence[Flag] | None = None,
    *,
    fill: Mapping[str, str] | None = None,
    partial: bool = False,
    note: Callable[[str], str] | None = None,
    groups: Mapping[str, str] | None = None,
) -> None:
    """Add one argument per `Flag` (default: every field of `cls`, `flags_of`) to `p`, in
    order; the dest is the field name.

    `fill` completes `{name}` placeholders of the help texts. `partial`: every flag defaults
    to unset (absent from the Namespace; `typed_values`), else to the field's default.
    `note(field)` is appended to a help that does not speak of its default already (the
    default in words: `default_note`, a preset's: trainer/flags.py). `groups`: argument
    group title -> description, for flags with a `group`. Raises TypeError for a field type
    with no flag."""
    hints = _type_hints(cls)
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}
    docs = _docs(cls)
    specs = flags_of(cls) if flags is None else tuple(flags)
    options = {f.field: f.option for f in specs}
    made: dict[str, argparse._ArgumentGroup] = {}
    for f in specs:
        where = f"{cls.__name__}.{f.field}"
        default = defaults[f.field]
        text = _fill(user_help(docs.get(f.field, ""), options), fill or {})
        if note is not None and not (f.required or f.positional or "default" in text.lower()):
            text += note(f.field)
        kw: dict[str, Any] = {"help": text.replace("%", "%%") or None}
        if f.metavar is not None:
            kw["metavar"] = f.metavar
        tp = unwrap_optional(hints[f.field])
        if f.nargs is not None and get_origin(tp) is tuple:
            element = get_args(tp)[0]
            kw |= {"nargs": f.nargs} | ({} if element is str else {"type": element})
        else:
            kw |= flag_kwargs(hints[f.field], default, where)
        if f.choices is not None:
            kw["choices"] = f.choices
        target: Any = p
        if f.group is not None:
            if f.group not in made:
                made[f.group] = p.add_argument_group(f.group, (groups or {}).get(f.group))
            target = made[f.group]
        if f.positional:
            target.add_argument(f.field, **kw)
            continue
        kw["dest"] = f.field
        if partial:
            kw["default"] = argparse.SUPPRESS
        else:  # a required flag is always typed: its field's default is never read
            kw["default"] = None if f.required else parser_default(default)
        if f.required:
            kw["required"] = True
        target.add_argument(*f.option_strings(), **kw)


def default_note(cls: type) -> Callable[[str], str]:
    """A `note` for `add_flags`: ` (default X)`, the field's default in words ("" when it
    has none to show)."""
    defaults = {f.name: f.default for f in dataclasses.fields(cls)}

    def note(name: str) -> str:
        words = default_words(defaults[name])
        return "" if words is None else f" (default {words})"

    return note


def range_problem(
    cls: type, values: Mapping[str, Any] | object, flags: Sequence[Flag] | None = None
) -> str | None:
    """The first value out of its field's declared range, as the one-line error naming the
    flag; None when all are in range (or unset). `values`: field -> value, or an instance
    of a dataclass with those fields; `flags` spells the options (default `flags_of(cls)`)."""
    get: Callable[[str], Any]
    if isinstance(values, Mapping):
        get = cast(Mapping[str, Any], values).get
    else:
        get = lambda name: getattr(values, name, None)  # noqa: E731
    specs = {f.field: f for f in (flags_of(cls) if flags is None else flags)}
    for f in dataclasses.fields(cls):
        rule = f.metadata.get("bounds")
        value = get(f.name)
        if rule is None or value is None or isinstance(value, bool):
            continue
        spec = specs.get(f.name, Flag(field=f.name))
        problem = rule.problem(spec.option, value)
        if problem is not None:
            return str(problem)
    return None


def from_namespace(cls: type[T], ns: argparse.Namespace) -> T:
    """The `cls` instance of the parsed arguments `ns` (repeatable flags as tuples)."""
    fields = dataclasses.fields(cast(Any, cls))
    return cls(**namespace_values(ns, (f.name for f in fields)))


def checked(cls: type[T], ns: argparse.Namespace) -> tuple[T, str | None]:
    """The `cls` instance of the parsed arguments `ns` and the first value out of its
    declared range as the one-line error naming the flag (None when all are in range).
    Each command prints that error its own way, after the checks it makes first."""
    values = from_namespace(cls, ns)
    return values, range_problem(cls, values)


def parse_command(
    parser: argparse.ArgumentParser, cls: type[T], argv: Sequence[str] | None = None
) -> tuple[T, str | None]:
    """`argv` (default `sys.argv[1:]`) parsed by `parser` into `cls`, with the range
    error `checked` gives; argparse's own errors exit 2 as usual."""
    return checked(cls, parser.parse_args(argv))


def typed_values(ns: argparse.Namespace, flags: Sequence[Flag]) -> dict[str, Any]:
    """The flags the user typed, by field name, from a `partial` parse: a partial mapping in
    which a flag left out is unset (repeated flags as tuples)."""
    return namespace_values(ns, (f.field for f in flags))


def values_for(source: type[T], flags: object, **extra: Any) -> T:
    """An instance of dataclass `source` from the fields of the flags instance `flags` that
    were placed from it (`shared(source, ...)`), with `extra` fields on top."""
    picked: dict[str, Any] = {}
    for f in dataclasses.fields(cast(Any, flags)):
        origin, name = f.metadata.get("shared", (None, ""))
        if origin is source:
            picked[name] = getattr(flags, f.name)
    return source(**picked, **extra)


# ---------------------------------------------------------------- parsers and --version


def command_parser(
    prog: str,
    description: str | None = None,
    *,
    epilog: str | None = None,
    usage: str | None = None,
    raw: bool = False,
    version: bool = True,
    sub: Any = None,
    help: str | None = None,
) -> argparse.ArgumentParser:
    """A command's parser (`sub`: a subparsers action it becomes a subcommand of, named
    `prog`, with `help`); `raw` keeps the description's and epilog's line breaks; every
    top-level command has `--version`."""
    kw: dict[str, Any] = {"description": description, "epilog": epilog, "usage": usage}
    if raw:
        kw["formatter_class"] = argparse.RawDescriptionHelpFormatter
    if sub is not None:
        p: argparse.ArgumentParser = sub.add_parser(prog, help=help, **kw)
    else:
        p = argparse.ArgumentParser(prog=prog, **kw)
    if version:
        add_version(p)
    return p


def subcommands(p: argparse.ArgumentParser, metavar: str) -> Any:
    """The subcommands of `p` (one is required; `dest` "cmd" names the one given)."""
    return p.add_subparsers(dest="cmd", required=True, metavar=metavar)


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
