"""Errors that cross package boundaries.

Each carries a message meant to be shown to a user as one line: it names the file and says
how to fix the problem.
"""

from __future__ import annotations


class BppError(Exception):
    """Base class of the project's user-facing errors."""


class EpisodeError(BppError):
    """An episode could not be read completely (truncated, corrupt, no image topic, ...)."""


class SidecarError(BppError):
    """A sidecar file is malformed or does not match the schema."""


class SidecarConflict(BppError):
    """A compare-and-swap save found the sidecar changed on disk since it was loaded."""

    def __init__(self, message: str, current_revision: int | None) -> None:
        super().__init__(message)
        self.current_revision = current_revision


class TaskError(BppError):
    """An unknown task name or a malformed task file."""
