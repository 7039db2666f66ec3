"""`bpp-train --config RUN/config.json`: train again with a saved run's configuration.

The saved `config` record is the base instead of a preset (it already holds the preset's
values and every flag the run was given), the flags given now override it, and the run's
episodes are the PATHs it was given (`paths` in config.json, absolute; runs saved before
that field list their training and held-out episodes). The new run goes to its own
`--out`, like any other.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from data_schemas.errors import BppError
from data_schemas.files import read_json
from data_schemas.records import RecordError
from trainer.core.config import TrainConfig


class SavedConfigError(BppError):
    """A `--config` file that cannot be rerun (missing, not a run's config.json, damaged)."""


@dataclass(frozen=True)
class SavedRun:
    """What a run's config.json says to train again."""

    #: The file it came from.
    path: Path
    cfg: TrainConfig
    #: The PATHs the run trained on (episodes or folders).
    paths: tuple[Path, ...]


def load_saved(where: Path) -> SavedRun:
    """The run described by `where` (a config.json, or the run folder holding one). Raises
    SavedConfigError naming the file and the fix."""
    path = where / "config.json" if where.is_dir() else where
    doc = read_json(
        path,
        SavedConfigError,
        missing=f"--config {where}: no such file; name a run's config.json",
        unreadable=lambda e: f"--config {path}: cannot be read as JSON ({e})",
    )
    if not isinstance(doc, dict) or not isinstance(doc.get("config"), dict):
        raise SavedConfigError(
            f"--config {path}: not a bpp-train config.json (no `config` record); name "
            "RUN/config.json of a trained run"
        )
    try:
        cfg = TrainConfig.from_json(doc["config"], f"{path}: config")
    except RecordError as e:
        raise SavedConfigError(str(e)) from None
    return SavedRun(path, cfg, _paths(doc))


def _paths(doc: dict[str, Any]) -> tuple[Path, ...]:
    """The PATHs the run was given; for runs saved before `paths`, its episodes."""
    if isinstance(doc.get("paths"), list):
        return tuple(Path(p) for p in doc["paths"] if isinstance(p, str))
    eps = [p for p in doc.get("episodes", []) if isinstance(p, str)]
    held = [e.get("path") for e in doc.get("val_episodes", []) if isinstance(e, dict)]
    return tuple(Path(p) for p in dict.fromkeys([*eps, *(p for p in held if isinstance(p, str))]))


def rerun_config(saved: SavedRun, overrides: Mapping[str, Any]) -> TrainConfig:
    """The saved config with `overrides` applied (None values are not given). As with a
    preset, a saved `episode_group` serves keyframe methods only: a run switched to another
    method shuffles plainly unless `episode_group` is given."""
    given = {k: v for k, v in overrides.items() if v is not None}
    cfg = saved.cfg.replace(**given)
    if "episode_group" not in given and not cfg.needs.keyframes:
        cfg = cfg.replace(episode_group=1)
    return cfg
