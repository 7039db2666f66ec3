"""The distilled detector's error (a leaf module: every part of `trainer.distill` raises it)."""

from __future__ import annotations

from data_schemas.errors import BppError


class DistillError(BppError):
    """The detector cannot be trained or loaded (no labels, bad folder, camera mismatch)."""
