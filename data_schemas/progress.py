"""Progress of long work: a bar on a terminal, plain flushed lines anywhere else.

A bar redrawn in place suits a person at a terminal, but in a file that nohup, SLURM or CI
collects it is either garbage or (tqdm disables itself off a TTY) nothing at all for
minutes. So `Progress` draws a tqdm bar on stderr only when stdout and stderr are both
terminals, and otherwise prints one self-contained line per report to stdout, flushed at
once, with the count, the rate and the time left:

    bpp-train: step 120/8000 loss 0.1234 val 0.0456 | 12.3 step/s, ETA 10:41

tqdm is imported only for a bar, so a command that never draws one does not pay for it.
"""

from __future__ import annotations

import sys
import time
from typing import Any, TextIO


def interactive() -> bool:
    """True when a person is watching: stdout and stderr are both terminals."""
    try:
        return sys.stdout.isatty() and sys.stderr.isatty()
    except (AttributeError, ValueError):  # a closed or replaced stream
        return False


def clock(seconds: float) -> str:
    """`seconds` as `m:ss` or `h:mm:ss` (`?` for a time that is not known yet)."""
    if not seconds >= 0 or seconds == float("inf"):  # NaN too
        return "?"
    s = round(seconds)
    h, rest = divmod(s, 3600)
    m, s = divmod(rest, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m}:{s:02d}"


class Progress:
    """Counts `done` of `total` units of work for the command `prog`.

    `update(n, note)` advances the count; off a terminal it prints a line when the count
    reaches a multiple of `every` (0: never by itself) or the total. `report(note)` prints
    a line now (off a terminal) or shows `note` beside the bar. `start` is work done before
    this process (a resumed run), left out of the rate. `bar`: force a bar (True) or lines
    (False); None decides by `interactive()`. `quiet`: neither (a DDP worker, `--quiet`)."""

    def __init__(
        self,
        prog: str,
        total: int,
        unit: str,
        *,
        every: int = 1,
        start: int = 0,
        bar: bool | None = None,
        out: TextIO | None = None,
        quiet: bool = False,
    ) -> None:
        self.prog, self.total, self.unit, self.every = prog, total, unit, every
        self.done = self._start = start
        self._t0 = time.perf_counter()
        self._out, self._quiet = out, quiet
        self._bar: Any = None
        if not quiet and (interactive() if bar is None else bar):
            from tqdm import tqdm

            self._bar = tqdm(
                total=total,
                initial=start,
                desc=prog,
                unit=unit,
                file=sys.stderr,
                dynamic_ncols=True,
            )

    def update(self, n: int = 1, note: str = "") -> None:
        """`n` more units done; off a terminal, a line at each `every` and at the end."""
        self.done += n
        if self._bar is not None:
            self._bar.update(n)
            if note:
                self._bar.set_postfix_str(note)
            return
        if self.every > 0 and (self.done % self.every == 0 or self.done == self.total):
            self.report(note)

    def grow(self, n: int) -> None:
        """`n` more units to do (work planned as it goes, like a labeling run's queries)."""
        self.total += n
        if self._bar is not None:
            self._bar.total = self.total
            self._bar.refresh()

    def report(self, note: str = "") -> None:
        """A line for the count so far with `note` (beside the bar on a terminal)."""
        if self._bar is not None:
            if note:
                self._bar.set_postfix_str(note)
            return
        if not self._quiet:
            print(self.line(note), file=self._out or sys.stdout, flush=True)

    def elapsed(self) -> float:
        """Seconds since this progress started."""
        return time.perf_counter() - self._t0

    def line(self, note: str = "") -> str:
        """`prog: unit done/total note | rate unit/s, ETA m:ss` (the rate once known)."""
        elapsed = time.perf_counter() - self._t0
        head = f"{self.prog}: {self.unit} {self.done}/{self.total}"
        if note:
            head += f" {note}"
        worked = self.done - self._start
        if worked <= 0 or elapsed <= 0:
            return head
        rate = worked / elapsed
        left = max(0, self.total - self.done) / rate
        speed = f"{rate:.3g} {self.unit}/s" if rate >= 1 else f"{1 / rate:.3g} s/{self.unit}"
        tail = f"ETA {clock(left)}" if self.done < self.total else f"took {clock(elapsed)}"
        return f"{head} | {speed}, {tail}"

    def close(self) -> None:
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self) -> Progress:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()
