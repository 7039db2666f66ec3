"""How long each command takes to print its `--help` (median of N runs), and what it imports.

    python benchmarks/cli_startup.py [--runs 3]

Each command and subcommand runs as the installed entry point would (`python -c "from MODULE
import main; main([... '--help'])"`) in a fresh interpreter of this venv, so the time
includes Python's start and every module the command imports before it parses. The target
is about a second on a 2-core machine; the `heavy` column names torch, mujoco, viser, cv2,
matplotlib or a VLM SDK when one was imported before `--help` printed (it should be empty:
commands import them after parsing). The last line is the slowest command against the
target. `cpu s` is the median user + system time of the run: on a machine other jobs keep
busy the wall time measures the queue, the CPU time still what the command costs. Not a
pass/fail test (tests/test_commands.py checks the imports, not the clock).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import time

#: (command as a user types it, module with `main`, arguments before `--help`)
COMMANDS: tuple[tuple[str, str, tuple[str, ...]], ...] = (
    ("bpp-label", "labeler.cli", ()),
    ("bpp-label export", "labeler.cli", ("export",)),
    ("bpp-label score", "labeler.cli", ("score",)),
    ("bpp-view", "viewer.cli", ()),
    ("bpp-train", "trainer.cli", ()),
    ("bpp-eval", "trainer.eval_cli", ()),
    ("bpp-sim", "sim.cli", ()),
    ("bpp-sim list", "sim.cli", ("list",)),
    ("bpp-sim record", "sim.cli", ("record",)),
    ("bpp-distill", "trainer.distill_cli", ()),
)
#: Modules that a `--help` should never wait for.
HEAVY = ("torch", "mujoco", "viser", "cv2", "google.genai", "openai", "matplotlib")
TARGET_S = 1.0

_PROBE = """
import sys
from {module} import main
try:
    main({argv!r})
except SystemExit:
    pass
heavy = [m for m in {heavy!r} if m in sys.modules]
sys.stderr.write("HEAVY=" + ",".join(heavy) + "\\n")
"""


def run_once(module: str, argv: tuple[str, ...]) -> tuple[float, float, str]:
    """Wall and CPU (user + system) seconds of one `--help` in a fresh interpreter, and the
    heavy modules it loaded. The CPU time barely moves when other jobs load the machine,
    the wall time does."""
    code = _PROBE.format(module=module, argv=[*argv, "--help"], heavy=HEAVY)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=os.environ.copy()
    )
    if done.returncode != 0:  # a command that fails to start is not fast, it is broken
        raise SystemExit(f"{module} {' '.join(argv)} --help failed:\n{done.stderr[-2000:]}")
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    heavy = ""
    for line in done.stderr.splitlines():
        if line.startswith("HEAVY="):
            heavy = line.removeprefix("HEAVY=")
    return wall, cpu, heavy


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs per command (default 3)")
    args = ap.parse_args()
    load = os.getloadavg()[0]
    print(
        f"--help wall time, median of {args.runs}, {os.cpu_count()} CPUs, load {load:.1f}, "
        f"{sys.executable}"
    )
    head = (
        f"{'command':18s} {'median s':>8s} {'min s':>6s} {'max s':>6s} {'cpu s':>6s}  heavy imports"
    )
    print(head)
    print("-" * len(head))
    worst = ("", 0.0)
    for name, module, argv in COMMANDS:
        times, cpus, heavy = [], [], ""
        for _ in range(max(1, args.runs)):
            wall, cpu, heavy = run_once(module, argv)
            times.append(wall)
            cpus.append(cpu)
        med = statistics.median(times)
        worst = max(worst, (name, med), key=lambda x: x[1])
        print(
            f"{name:18s} {med:8.2f} {min(times):6.2f} {max(times):6.2f} "
            f"{statistics.median(cpus):6.2f}  {heavy or '-'}"
        )
    print(
        f"slowest: {worst[0]} {worst[1]:.2f} s = {worst[1] / TARGET_S:.1f}x the "
        f"{TARGET_S:g} s target"
    )


if __name__ == "__main__":
    main()
