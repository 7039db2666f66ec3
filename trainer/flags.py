"""bpp-train's config flags: `TrainConfig` fields through the one flag generator
(`data_schemas.cli_flags`), with the preset notes on top.

Each flag's help is the field's `#:` comment, its type, choices and action the field's
annotation, its range the field's metadata (`data_schemas.cli_flags`). Every config flag
defaults to unset (`partial`): the parse holds only the flags the user typed
(`typed_values`), so the preset's value, a saved run's or a resumed run's stands unless the
flag is passed. The help says that value in words (`preset_note`: the default preset's, and
the others' where they differ), names other fields by their flags, and reads a doc's
"None: ..." sentence (what an unset field means) as "Default: ...".
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

from data_schemas.cli_flags import Flag, add_flags, default_words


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
    options = {f.field: f.option for f in flags}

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


def add_config_flags(
    p: argparse.ArgumentParser,
    cls: type,
    flags: Sequence[Flag],
    presets: Mapping[str, Any] | None = None,
    default_preset: str = "",
) -> None:
    """Add one flag per entry of `flags` for the fields of dataclass `cls` (dest: the field
    name), each unset unless typed. With `presets` (name -> instance of `cls`), each help
    ends with the value the `default_preset` gives the field and the other presets' where
    they differ. Raises TypeError for a field type it cannot map."""
    note = None
    if presets is not None:
        note = lambda field: preset_note(field, presets, default_preset)  # noqa: E731
    add_flags(p, cls, flags, partial=True, note=note)
