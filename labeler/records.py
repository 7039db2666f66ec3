"""The records of a labeling run: its settings in (`LabelConfig`), one result per episode
out (`EpisodeResult`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from data_schemas.tasks import Task

Status = Literal["labeled", "incomplete", "skipped", "failed", "conflict"]


@dataclass(frozen=True)
class LabelConfig:
    """Run settings (the `bpp-label` flags, resolved)."""

    task: Task
    rate_hz: float
    cameras: tuple[str, ...] = ()
    concurrency: int = 8
    rpm: float | None = None
    timeout_s: float = 60.0
    retries: int = 5
    out_dir: Path | None = None
    force: bool = False
    dry_run: bool = False
    max_image_side: int | None = None
    #: How long a query keeps retrying 429 (rate limited) replies before giving up, s.
    patience_s: float = 300.0
    #: Re-asks with a stricter instruction after an unparseable reply.
    reasks: int = 2
    #: Episodes prepared or in flight at once (bounds memory).
    episode_window: int = 4
    seed: int = 0


@dataclass
class EpisodeResult:
    """What happened to one episode; `message` is one line for the user."""

    path: Path
    status: Status
    message: str = ""
    queries: int = 0
    new: int = 0
    cached: int = 0
    unknown: int = 0
    keyframes: int = 0
    tokens: int = 0
    images: int = 0
    frames_fetched: int = 0
    est_tokens: int = 0
    #: A forced relabel replaced a human review; the old file was kept at `backup`.
    replaced_review: bool = False
    backup: str = ""
