"""SIGTERM and SIGINT stop a run at a step boundary, so the checkpoint saved is exact.

A scheduler preempting a job sends SIGTERM (and SIGKILL a while later); Ctrl-C sends SIGINT.
Either, arriving while steps run, is only noted: the loop finishes the step it is in,
saves a checkpoint of that step and raises `Interrupted`, which the CLI reports as one
line and exits 128 + the signal number (143, 130). Arriving outside the steps (start-up,
data loading) it raises `Interrupted` at once: there is nothing new to save. A second
signal while the first is being honoured raises at once too (whoever insists gets the
stop; a save cut short leaves the previous checkpoint intact).

`Interrupted` is a `KeyboardInterrupt`, so code that lets Ctrl-C through lets it through.
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from types import FrameType
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # torch is imported only where a run needs it: signals work before that
    import torch

    from trainer.core import ddp

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class Interrupted(KeyboardInterrupt):
    """The run stopped on a signal. `step`: the step checkpointed (None: nothing saved)."""

    def __init__(self, signum: int, step: int | None = None) -> None:
        super().__init__(signal.Signals(signum).name)
        self.signum = signum
        self.step = step

    @property
    def exit_code(self) -> int:
        return 128 + self.signum

    def line(self) -> str:
        """What the CLI prints (after the run folder's name)."""
        name = signal.Signals(self.signum).name
        if self.step is None:
            return f"interrupted by {name}; nothing new saved, any checkpoint there is intact"
        return (
            f"interrupted by {name}: checkpoint saved at step {self.step}; continue with --resume"
        )


@dataclass
class StopRequest:
    """What the signal handlers share with the loop. `signum`: the signal received while
    `deferring` (None: none)."""

    signum: int | None = None
    deferring: bool = False

    def handle(self, signum: int, frame: FrameType | None) -> None:
        if self.deferring and self.signum is None:
            self.signum = signum
            return
        raise Interrupted(signum)

    @contextlib.contextmanager
    def deferred(self) -> Iterator[None]:
        """Note signals instead of raising while the block runs (the training steps)."""
        self.deferring = True
        try:
            yield
        finally:
            self.deferring = False


@contextlib.contextmanager
def stop_signals() -> Iterator[StopRequest]:
    """Route SIGTERM and SIGINT to a `StopRequest` while the block runs (main thread only;
    elsewhere the request never fires), then restore the previous handlers."""
    req = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield req
        return
    old = {s: signal.signal(s, req.handle) for s in SIGNALS}
    try:
        yield req
    finally:
        for s, h in old.items():
            signal.signal(s, h)


def ignore_in_worker(worker_id: int) -> None:
    """A DataLoader `worker_init_fn`: workers leave SIGTERM and SIGINT to the training
    process, which stops at a step boundary and then shuts them down. A worker killed by a
    signal sent to the whole process group (Ctrl-C, a scheduler preempting the job) would
    make torch raise in the training process in the middle of a step instead."""
    for s in SIGNALS:
        signal.signal(s, signal.SIG_IGN)


def agreed_signal(req: StopRequest | None, info: ddp.DistInfo, device: torch.device) -> int | None:
    """The signal that stops the run after this step, or None. Under torchrun every rank
    calls this each step and all get the same answer (each may have seen the signal at a
    different step): SIGTERM if any rank saw it, else SIGINT if any did."""
    mine = req.signum if req is not None else None
    if not info.enabled:
        return mine
    import torch

    from trainer.core import ddp

    seen = torch.tensor(
        [float(mine == signal.SIGTERM), float(mine == signal.SIGINT)], device=device
    )
    term, intr = (float(x) for x in ddp.all_reduce_sum(info, seen))
    return signal.SIGTERM if term else signal.SIGINT if intr else None
