"""One trainer per run folder, and a trained run is never overwritten by accident.

`claim(run_dir, resume)` is held for a whole `bpp-train` run. It takes an exclusive
`flock` on `RUN/.bpp-train.lock` without waiting: a second trainer on the same folder would
interleave its checkpoints and metrics with the first one's (both exiting 0, one run
silently lost), so it is refused at once, naming the pid that holds the folder. The lock
file is never deleted (deleting it would let two trainers lock different inodes); the
kernel drops the lock when its process dies, so a killed run never leaves the folder
locked. Under the lock, a folder that already holds a trained run (a checkpoint) is refused
unless the run is resumed: training afresh there would delete its checkpoints and metrics.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
from collections.abc import Iterator
from pathlib import Path

import torch

from data_schemas.errors import BppError
from trainer.core import ddp
from trainer.core.checkpoint import INDEX

LOCK_NAME = ".bpp-train.lock"


class RunFolderError(BppError):
    """The run folder cannot be used: in use, holds a run, or not a writable folder."""


class ResumeFlagError(BppError):
    """A flag given with --resume contradicts the saved run (a usage error: exit 2)."""


def trained_run(run_dir: Path) -> str | None:
    """What shows a trained run in `run_dir` ("a checkpoint at step N", "checkpoint files"),
    or None. Metrics or a config without a checkpoint are not a run: nothing could resume
    them."""
    try:
        names = [p.name for p in run_dir.iterdir()]
    except OSError:
        return None
    if INDEX in names:
        from trainer.core.checkpoint import CheckpointError, read_index

        try:
            return f"a checkpoint at step {read_index(run_dir)['step']}"
        except (CheckpointError, KeyError):
            return f"a damaged checkpoint ({INDEX})"
    if any(n.endswith(".safetensors") for n in names):
        return "checkpoint files"
    return None


def _holder(fd: int) -> str:
    with contextlib.suppress(OSError, ValueError):
        pid = int(os.pread(fd, 32, 0).decode().strip() or "x")
        return f" (pid {pid})"
    return ""


@contextlib.contextmanager
def claim(run_dir: Path, resume: bool) -> Iterator[None]:
    """Hold `run_dir` for one trainer (see the module docstring). Raises RunFolderError."""
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        # 0666 less the umask, like every other file of the run
        fd = os.open(run_dir / LOCK_NAME, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
    except OSError as e:
        raise RunFolderError(
            f"{run_dir}: cannot be used as a run folder ({e.strerror or e}); pass another --out"
        ) from None
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            if e.errno not in (errno.EWOULDBLOCK, errno.EAGAIN):
                raise RunFolderError(
                    f"{run_dir}: cannot lock the run folder ({e.strerror}); pass another --out"
                ) from None
            raise RunFolderError(
                f"{run_dir} is in use by another bpp-train{_holder(fd)}; wait for it to "
                "finish or pass another --out"
            ) from None
        with contextlib.suppress(OSError):  # who holds it, for the refusal above
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        held = None if resume else trained_run(run_dir)
        if held is not None:
            raise RunFolderError(
                f"{run_dir}: holds a trained run ({held}); pass --resume to continue it, "
                "or another --out for a new run"
            )
        yield
    finally:
        os.close(fd)  # releases the lock


@contextlib.contextmanager
def claim_all_ranks(
    run_dir: Path, resume: bool, info: ddp.DistInfo, device: torch.device
) -> Iterator[None]:
    """`claim` by the main process (the one that writes the folder); under torchrun every
    rank learns whether it was refused, so a refused rank 0 leaves no rank waiting."""
    with contextlib.ExitStack() as held:
        refused: BppError | None = None
        if info.is_main:
            try:
                held.enter_context(claim(run_dir, resume))
            except BppError as e:
                refused = e
        if info.enabled:
            flag = torch.tensor([float(refused is not None)], device=device)
            if float(ddp.all_reduce_sum(info, flag)[0]) > 0 and refused is None:
                refused = RunFolderError(f"{run_dir}: refused by rank 0 (see its message)")
        if refused is not None:
            raise refused
        yield


def check_resume_stop(run_dir: Path, saved_step: int, stop: int, flag: str) -> None:
    """Refuse to resume to a step below the checkpoint's (`flag` names the flag that set
    `stop`): training cannot go back, and the run's config would disagree with its
    checkpoint."""
    if stop < saved_step:
        raise ResumeFlagError(
            f"{run_dir}: its checkpoint is at step {saved_step}; {flag} {stop} is below it. "
            f"Pass {flag} above {saved_step} to train on, or another --out for a new run"
        )
