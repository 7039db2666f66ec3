"""`data_schemas.progress`: plain flushed lines off a terminal, a count, rate and ETA each."""

from __future__ import annotations

import io
import subprocess
import sys

from data_schemas.progress import Progress, clock


class _Flushes(io.StringIO):
    """A stream that counts its flushes (a line in a log file must not wait in a buffer)."""

    flushes = 0

    def flush(self) -> None:
        self.flushes += 1
        super().flush()


def test_lines_at_every_mark_and_at_the_end_each_flushed() -> None:
    out = _Flushes()
    p = Progress("bpp-eval", 5, "episode", every=2, bar=False, out=out)
    for i in range(5):
        p.update(1, f"seed {i}")
    lines = out.getvalue().splitlines()
    assert [line.split(" | ")[0] for line in lines] == [
        "bpp-eval: episode 2/5 seed 1",
        "bpp-eval: episode 4/5 seed 3",
        "bpp-eval: episode 5/5 seed 4",
    ]
    assert "ETA" in lines[0] and "took" in lines[-1]
    assert out.flushes >= len(lines)


def test_every_zero_prints_only_what_is_reported() -> None:
    out = io.StringIO()
    p = Progress("bpp-train", 100, "step", every=0, start=40, bar=False, out=out)
    for _ in range(30):
        p.update()
    assert out.getvalue() == ""
    p.report("loss 0.5000")
    (line,) = out.getvalue().splitlines()
    assert line.startswith("bpp-train: step 70/100 loss 0.5000 | ")
    assert "step/s" in line or "s/step" in line


def test_quiet_prints_nothing() -> None:
    out = io.StringIO()
    p = Progress("bpp-train", 3, "step", bar=False, out=out, quiet=True)
    for _ in range(3):
        p.update()
    p.report("x")
    assert out.getvalue() == ""


def test_clock_reads_as_minutes_or_hours() -> None:
    assert [clock(s) for s in (0, 59.4, 61, 3600 + 62)] == ["0:00", "0:59", "1:01", "1:01:02"]
    assert clock(float("nan")) == clock(float("inf")) == "?"


def test_a_pipe_gets_lines_not_a_bar() -> None:
    code = (
        "from data_schemas.progress import Progress\n"
        "p = Progress('bpp-sim', 2, 'episode')\n"
        "p.update(1, 'a'); p.update(1, 'b'); p.close()\n"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
    )
    assert [line.split(" | ")[0] for line in done.stdout.splitlines()] == [
        "bpp-sim: episode 1/2 a",
        "bpp-sim: episode 2/2 b",
    ]
    assert done.stderr == ""


def test_work_planned_as_it_goes_grows_the_total() -> None:
    out = io.StringIO()
    p = Progress("bpp-label", 0, "query", every=2, bar=False, out=out)
    p.grow(2)
    p.update()
    p.update()  # 2/2: a line
    p.grow(2)
    p.update()
    p.update()  # 4/4
    assert [x.split(" | ")[0] for x in out.getvalue().splitlines()] == [
        "bpp-label: query 2/2",
        "bpp-label: query 4/4",
    ]
