"""One codec for the project's own JSON records (the run config and stats in config.json
and checkpoint.json, detector.json, the labeler's batch job state): frozen dataclasses
checked field by field against their annotations, with errors that name the file and the
field. It lives in data_schemas, the lowest layer, so every package can use it.

`encode(record)` is the JSON object of a record: its fields in declaration order (the key
order of files written, which saved runs and tests read back), tuples as lists, nested
records as objects. `decode(cls, obj, where, fix)` accepts JSON as `encode` wrote it:
lists for tuple fields, ints for float fields. Keys the dataclass does not have are ignored
(a newer version wrote them); a missing field takes `legacy[name]` (the value that
reproduces what runs saved before the field existed computed), else the field's default,
else it is an error.
"""

from __future__ import annotations

import dataclasses
import types
from collections.abc import Mapping
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

from data_schemas.errors import BppError

T = TypeVar("T")


class RecordError(BppError):
    """A saved record does not decode; the message names the file, the field and the fix."""


def encode(record: Any) -> dict[str, Any]:
    """The JSON object of dataclass instance `record` (see the module docstring); what
    `decode(type(record), ...)` reads back as an equal record."""
    return {f.name: _plain(getattr(record, f.name)) for f in dataclasses.fields(record)}


def _plain(v: Any) -> Any:
    """`v` as JSON values: records as objects, tuples and lists as lists, dicts copied."""
    if dataclasses.is_dataclass(v) and not isinstance(v, type):
        return encode(v)
    if isinstance(v, tuple | list):
        return [_plain(x) for x in v]
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    return v


def decode(
    cls: type[T],
    obj: object,
    where: str,
    fix: str,
    legacy: Mapping[str, Any] | None = None,
    error: type[BppError] = RecordError,
) -> T:
    """`obj` (parsed JSON) as dataclass `cls`. Raises `error` with "`where`: field ...; `fix`"."""
    if not isinstance(obj, dict):
        raise error(f"{where}: expected an object, got {type(obj).__name__}; {fix}")
    hints = get_type_hints(cls)
    kw: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        if f.name in obj:
            value = obj[f.name]
        elif legacy is not None and f.name in legacy:
            value = legacy[f.name]
        elif f.default is not dataclasses.MISSING or f.default_factory is not dataclasses.MISSING:
            continue
        else:
            raise error(f"{where}: missing field {f.name!r}; {fix}")
        try:
            kw[f.name] = _value(hints[f.name], value)
        except TypeError as e:
            raise error(f"{where}: field {f.name!r}: {e}; {fix}") from None
    return cls(**kw)


def _value(tp: Any, v: Any) -> Any:
    """`v` checked against annotation `tp` (lists as tuples). Raises TypeError saying what
    was expected."""
    origin, args = get_origin(tp), get_args(tp)
    if tp is Any:
        return v
    if origin in (Union, types.UnionType):
        if v is None and type(None) in args:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            return _value(rest[0], v)
        raise TypeError(f"no decoder for {tp}")
    if origin is Literal:
        if v not in args:
            raise TypeError(f"expected one of {', '.join(map(repr, args))}, got {v!r}")
        return v
    if origin is tuple and len(args) == 2 and args[1] is Ellipsis:
        if not isinstance(v, list | tuple):
            raise TypeError(f"expected a list, got {v!r}")
        return tuple(_value(args[0], x) for x in v)
    if origin is dict or tp is dict:
        if not isinstance(v, dict):
            raise TypeError(f"expected an object, got {v!r}")
        return dict(v)
    if tp is bool:
        if not isinstance(v, bool):
            raise TypeError(f"expected true or false, got {v!r}")
        return v
    if tp is int:
        if isinstance(v, bool) or not isinstance(v, int):
            raise TypeError(f"expected an integer, got {v!r}")
        return v
    if tp is float:
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise TypeError(f"expected a number, got {v!r}")
        return v  # an int stays an int, so a re-saved record is byte-identical
    if tp is str:
        if not isinstance(v, str):
            raise TypeError(f"expected a string, got {v!r}")
        return v
    raise TypeError(f"no decoder for {tp}")
