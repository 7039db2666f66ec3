"""Where a run's batch jobs are remembered: a small JSON file next to the response cache.

A job is filed under the digest of the sorted request keys it answers, so a re-run that
needs the same requests finds the job and polls it instead of submitting it again, while a
re-run after a partial result needs other keys and gets a new job. The file is replaced
atomically (write to a temporary file, then rename) after every change.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from data_schemas.files import atomic_write
from data_schemas.records import decode, encode
from labeler.errors import BatchStateError


@dataclass(frozen=True)
class JobRecord:
    """A submitted job: provider ("gemini" | "openai"), its id, model, size, unix time."""

    provider: str
    job_id: str
    model: str
    n_requests: int
    submitted: float


def state_path(cache_path: Path) -> Path:
    """`<cache>.batches.json` beside the cache file."""
    return cache_path.with_name(cache_path.name + ".batches.json")


def keys_digest(keys: Iterable[str]) -> str:
    """Digest of a set of request keys (order does not matter)."""
    h = hashlib.sha256()
    for key in sorted(set(keys)):
        h.update(key.encode() + b"\n")
    return h.hexdigest()


_FIX = "delete it to submit the jobs again (jobs already submitted are then paid twice)"


def _read(path: Path) -> dict[str, JobRecord]:
    """The jobs filed in `path`. Raises BatchStateError naming the file, the job and the
    field that does not decode."""
    where = f"{path}: unreadable batch job state"
    try:
        raw = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise BatchStateError(f"{where} ({type(e).__name__}); {_FIX}") from None
    jobs = raw.get("jobs") if isinstance(raw, dict) else None
    if not isinstance(jobs, dict):
        raise BatchStateError(f"{where}: no 'jobs' object; {_FIX}")
    return {
        d: decode(JobRecord, r, f"{where}: job {d[:12]}", _FIX, error=BatchStateError)
        for d, r in jobs.items()
    }


class BatchState:
    """digest of request keys -> `JobRecord`, persisted at `path`."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._jobs: dict[str, JobRecord] = {}
        if path.exists():
            self._jobs = _read(path)

    def get(self, digest: str) -> JobRecord | None:
        return self._jobs.get(digest)

    def put(self, digest: str, record: JobRecord) -> None:
        self._jobs[digest] = record
        self._save()

    def drop(self, digest: str) -> None:
        if self._jobs.pop(digest, None) is not None:
            self._save()

    def __len__(self) -> int:
        return len(self._jobs)

    def _save(self) -> None:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        body = json.dumps({"jobs": {d: encode(r) for d, r in self._jobs.items()}}, indent=1)
        atomic_write(self.path, body.encode())
