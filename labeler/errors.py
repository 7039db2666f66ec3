"""The labeler's errors, in one leaf module every part may import (plugins included).

All are `BppError`s: the CLI prints their message as one line. A VLM backend's per-attempt
errors (`RetryableError`, `RequestRejected`, `AuthError`) belong to the backend contract and
live beside it in `labeler.vlm.base`.
"""

from __future__ import annotations

from data_schemas.errors import BppError


class RunStopped(BppError):
    """The run cannot go on (bad credentials); finished sidecars are kept."""


class QuotaExhausted(BppError):
    """The day's request quota is used up; the run stops and a later run resumes it."""


class CacheError(BppError):
    """The response cache cannot be used; the message names the file and the fix."""


class BackendConfigError(BppError):
    """A backend cannot be built from the given flags (e.g. `--vlm openai` without `--model`)."""


class BatchApiError(BppError):
    """A batch API call failed (the message is one line, without the key)."""


class BatchStateError(BppError):
    """The state file cannot be read."""


class ExportError(BppError):
    """An export cannot be written (destination exists, unsupported input, ...)."""


class ScoreError(BppError):
    """A reference or detector result is missing or unreadable for one episode."""
