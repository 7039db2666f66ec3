"""Reliability rows 27, 28 and 29: `bpp-train`'s run folder. A folder holding a trained run
is refused without --resume; one trainer per folder (a lock); SIGTERM/SIGINT checkpoint
the step and exit 143/130 with one line; a full disk, a resume to fewer steps, skipped
episodes and file modes each get one true line.

Waits are on the event itself (a file appearing, a process ending) with a generous ceiling,
so a loaded two-core machine only makes them slower, never failing."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import pytest

from tests.reliability.helpers import fill, tmpfs
from tests.trainer.factory import TINY, make_dataset_dir, write_episode
from trainer.cli import main
from trainer.core.checkpoint import INDEX, load_checkpoint

pytestmark = pytest.mark.slow
TASK = "fixed_password"
CEILING_S = 300.0
ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset_dir(tmp_path_factory.mktemp("rel_runs"), n=2)


def _args(data: Path, run: Path, *extra: str, method: str = "current") -> list[str]:
    return [str(data), "--task", TASK, "--method", method, "--out", str(run), *TINY, *extra]


def _spawn(args: list[str]) -> subprocess.Popen[str]:
    """`bpp-train args` in a session of its own (so a signal can go to its whole group)."""
    return subprocess.Popen(
        [sys.executable, "-m", "trainer.cli", *args, "--threads", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        start_new_session=True,
    )


def _wait_for(cond: Callable[[], bool], proc: subprocess.Popen[str] | None = None) -> None:
    """Until `cond()` (or `proc` ended, which the caller's asserts then report)."""
    deadline = time.monotonic() + CEILING_S
    while not cond():
        if proc is not None and proc.poll() is not None:
            return
        assert time.monotonic() < deadline, f"not met in {CEILING_S:.0f} s"
        time.sleep(0.05)


def _rows(run: Path) -> list[dict]:
    p = run / "metrics.jsonl"
    if not p.exists():
        return []
    return [json.loads(x) for x in p.read_text().splitlines() if x.endswith("}")]


def _snapshot(run: Path) -> dict[str, str]:
    """sha256 of every file of the run but the lock (what a refused command must not touch)."""
    return {
        p.name: hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(run.iterdir())
        if p.is_file() and p.name != ".bpp-train.lock"
    }


def _ours(err: str) -> list[str]:
    """bpp-train's own lines on stderr (discovery warnings about the episodes aside)."""
    return [ln for ln in err.splitlines() if ln.startswith("bpp-train:")]


# ---------------------------------------------------------------- row 27


def test_row27_a_trained_run_folder_is_refused_without_resume(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    run = tmp_path / "run"
    assert main(_args(data, run, "--steps", "3")) == 0
    before = _snapshot(run)
    capsys.readouterr()
    rc = main(_args(data, run, "--steps", "5"))
    cap = capsys.readouterr()
    lines = _ours(cap.err)
    after = _snapshot(run)
    assert rc == 1, cap.err
    assert len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert str(run) in lines[0] and "--resume" in lines[0] and "another --out" in lines[0]
    assert "step 3" in lines[0]
    assert after == before  # checkpoints, metrics, config and plot untouched
    assert load_checkpoint(run).step == 3
    # The fix the line names works, and an empty folder is still a fine --out.
    assert main(_args(data, run, "--steps", "5", "--resume")) == 0
    assert load_checkpoint(run).step == 5
    assert [r["step"] for r in _rows(run) if "loss" in r] == list(range(5))
    empty = tmp_path / "empty"
    empty.mkdir()
    assert main(_args(data, empty, "--steps", "1")) == 0
    record_figure(
        27,
        "bpp-train into a folder holding a 3-step run, without --resume",
        f"exit {rc}, {len(lines)} line naming the folder, the checkpoint's step and the fix "
        f"(--resume or another --out); {len(before)} files byte-identical after; the "
        "--resume it names trained on to step 5; an empty folder is accepted",
    )


# ---------------------------------------------------------------- row 28


def test_row28_a_second_trainer_on_one_run_folder_is_refused_at_once(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    run = tmp_path / "run"
    first = _spawn(_args(data, run, "--steps", "100000", "--ckpt-every", "100000"))
    try:
        _wait_for(lambda: len(_rows(run)) >= 2, first)
        assert first.poll() is None, first.communicate()[1]
        results = {}
        for extra in ((), ("--resume",)):
            capsys.readouterr()
            t0 = time.monotonic()
            rc = main(_args(data, run, "--steps", "4", *extra))
            took = time.monotonic() - t0
            cap = capsys.readouterr()
            results[" ".join(extra) or "new run"] = (rc, _ours(cap.err), took, cap.err)
        want = (
            f"bpp-train: {run} is in use by another bpp-train (pid {first.pid}); wait for "
            "it to finish or pass another --out"
        )
        for rc, lines, _, full in results.values():
            assert rc == 1 and lines == [want], full
        assert first.poll() is None
        rows_then = len(_rows(run))
        _wait_for(lambda: len(_rows(run)) > rows_then, first)  # the first goes on training
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=CEILING_S)
    finally:
        if first.poll() is None:
            first.kill()
            first.communicate()
    assert first.returncode == 143, err
    steps = [r["step"] for r in _rows(run) if "loss" in r]
    saved = load_checkpoint(run).step
    assert steps == list(range(saved))  # one row per step: nothing from the refused ones
    # The lock went with the process: the next trainer takes the folder at once.
    assert main(_args(data, run, "--steps", str(saved + 1), "--resume")) == 0
    took = max(t for _, _, t, _ in results.values())
    record_figure(
        28,
        "a second bpp-train on a run folder in use (new run, then --resume)",
        f"both refused with exit 1 and one line naming the folder and the holder's pid, in "
        f"at most {took:.1f} s; the first trained on (one metrics row per step, checkpoint "
        f"at step {saved} on SIGTERM); a resume after it exited took the folder",
    )


# ---------------------------------------------------------------- row 29


def test_row29_sigterm_and_sigint_checkpoint_the_step_and_print_one_line(
    data: Path, tmp_path: Path, record_figure
) -> None:
    run = tmp_path / "run"
    figures = []
    cases = (
        (signal.SIGTERM, 143, "to the trainer", ()),
        (signal.SIGINT, 130, "to the trainer", ()),
        # what a scheduler or Ctrl-C does: the whole process group, loader workers too
        (signal.SIGTERM, 143, "to its process group, 1 loader worker", ("--num-workers", "1")),
    )
    for i, (sig, code, where, extra) in enumerate(cases):
        long_run = ("--steps", "100000", "--ckpt-every", "100000", *extra)
        proc = _spawn(_args(data, run, *long_run, *(["--resume"] * bool(i))))
        _wait_for(partial(lambda b: len(_rows(run)) >= b + 3, len(_rows(run))), proc)
        if extra:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        _, err = proc.communicate(timeout=CEILING_S)
        lines = _ours(err)
        assert proc.returncode == code, err
        assert "Traceback" not in err and len(lines) == 1, err
        step = load_checkpoint(run).step
        assert lines[0] == (
            f"bpp-train: {run}: interrupted by {sig.name}: checkpoint saved at step {step}; "
            "continue with --resume"
        )
        # The checkpoint is of the step the signal came in: every step before it is logged.
        assert [r["step"] for r in _rows(run) if "loss" in r] == list(range(step))
        figures.append(f"{sig.name} {where}: exit {code}, 1 line, checkpoint at step {step}")
    final = step + 2
    assert main(_args(data, run, "--steps", str(final), "--resume")) == 0
    assert [r["step"] for r in _rows(run) if "loss" in r] == list(range(final))
    record_figure(
        29,
        "SIGTERM, SIGINT, SIGTERM to the group, each on the resumed run (checkpoint every "
        "100,000 steps)",
        "; ".join(figures) + f"; --resume went on to step {final} with one metrics row per step",
    )


def test_row29_a_full_disk_during_a_checkpoint_keeps_the_previous_one(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    with tmpfs(8192) as disk:
        run = disk / "run"
        cache = ["--cache-dir", str(tmp_path / "cache")]
        assert main(_args(data, run, "--steps", "2", *cache)) == 0

        def saved() -> dict[str, str]:
            return {k: v for k, v in _snapshot(run).items() if k == INDEX or "-0000" in k}

        before = saved()
        filled = fill(disk)
        # Room for the metrics rows, not for a checkpoint (its files are ~3 MB).
        with open(disk / "filler", "r+b") as f:
            f.truncate(max(0, filled - 64 * 1024))
        capsys.readouterr()
        rc = main(_args(data, run, "--steps", "4", "--resume", *cache))
        cap = capsys.readouterr()
        lines = _ours(cap.err)
        after = saved()
        ck = load_checkpoint(run)  # verifies every tensor file
        temps = [p.name for p in run.iterdir() if p.name.endswith(".tmp")]
        (disk / "filler").unlink()
        resumed = main(_args(data, run, "--steps", "4", "--resume", *cache))
        end = load_checkpoint(run).step
    assert rc == 1 and len(lines) == 1 and "Traceback" not in cap.err, cap.err
    assert str(run) in lines[0] and "disk full" in lines[0], lines
    assert "the checkpoint at step 2 is intact" in lines[0] and "--resume" in lines[0]
    assert ck.step == 2 and not temps
    assert after == before  # the step-2 files untouched, no half-saved step-4 file left
    assert resumed == 0 and end == 4
    record_figure(
        29,
        "disk full (a real 8 MiB tmpfs, 64 KiB left) while saving the step-4 checkpoint",
        f"exit {rc}, one line: {lines[0].split(': ', 2)[-1]!r}; the step-2 checkpoint "
        f"verifies, byte-identical, no temp or half-saved files; after freeing space the "
        "same --resume reached step 4",
    )


def test_row29_resume_to_fewer_steps_is_refused_before_anything_is_written(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    run = tmp_path / "run"
    assert main(_args(data, run, "--steps", "4")) == 0
    before = _snapshot(run)
    capsys.readouterr()
    rc = main(_args(data, run, "--steps", "3", "--resume"))
    cap = capsys.readouterr()
    lines = _ours(cap.err)
    assert rc == 2, cap.err
    assert len(lines) == 1 and "step 4" in lines[0] and "--steps 3" in lines[0], cap.err
    assert "trained to step" not in cap.out
    rc_at = main(_args(data, run, "--stop-at", "2", "--resume"))
    # A bare resume of a finished run trains nothing and says so, changing nothing.
    capsys.readouterr()
    rc_same = main(_args(data, run, "--resume"))
    same = capsys.readouterr()
    assert rc_at == 2
    assert rc_same == 0 and "already trained to step 4" in same.out and "loss" not in same.out
    assert _snapshot(run) == before  # config.json still agrees with the checkpoint
    record_figure(
        29,
        "--resume --steps 3 (and --stop-at 2) on a run checkpointed at step 4",
        f"exit {rc} and {rc_at}, one line naming step 4; config.json, metrics and "
        "checkpoint byte-identical; a bare resume of the finished run says 'already "
        "trained to step 4' (no loss nan) and changes nothing",
    )


def test_row29_skipped_episodes_are_counted_and_strict_refuses_them(
    data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], record_figure
) -> None:
    eps = tmp_path / "eps"
    shutil.copytree(data, eps)
    whole = write_episode(tmp_path / "whole.mcap", seed=7)
    (eps / "ep_cut.mcap").write_bytes(whole.read_bytes()[: whole.stat().st_size // 2])
    (eps / "ep_1.mcap.fixed_password.keyframes.json").write_text("{not json")  # bpp only
    cases = {}
    for name, method, extra in (
        ("current", "current", ()),
        ("bpp", "bpp", ()),
        ("strict", "current", ("--strict",)),
    ):
        run = tmp_path / name
        capsys.readouterr()
        rc = main(_args(eps, run, "--steps", "1", *extra, method=method))
        cap = capsys.readouterr()
        cases[name] = (rc, [ln for ln in _ours(cap.err) if "episodes" in ln], run)
    rc, lines, _ = cases["current"]
    assert rc == 0 and len(lines) == 1, lines
    assert lines[0].startswith("bpp-train: 1 of 3 episodes skipped (first: ")
    assert "ep_cut.mcap" in lines[0]
    rc, lines, _ = cases["bpp"]
    assert rc == 0 and len(lines) == 1 and "2 of 3 episodes skipped" in lines[0], lines
    rc, lines, run = cases["strict"]
    assert rc == 1 and len(lines) == 1 and "--strict" in lines[0], lines
    assert "1 of 3 episodes unusable" in lines[0]
    assert not (run / INDEX).exists()
    record_figure(
        29,
        "a truncated episode (and, for bpp, a bad sidecar) among 3; then --strict",
        f"exit 0 with '1 of 3 episodes skipped (first: ...ep_cut.mcap...)' (bpp: 2 of 3); "
        f"--strict: exit {rc}, one line, no run written",
    )


@pytest.mark.parametrize("umask", [0o022, 0o002], ids=["umask022", "umask002"])
def test_row29_checkpoint_files_honour_the_umask(
    data: Path, tmp_path: Path, umask: int, record_figure
) -> None:
    run = tmp_path / "run"
    old = os.umask(umask)
    try:
        assert main(_args(data, run, "--steps", "1")) == 0
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in run.iterdir() if p.is_file()}
    want = 0o666 & ~umask
    assert modes and set(modes.values()) == {want}, {k: oct(v) for k, v in modes.items()}
    record_figure(
        29,
        f"file modes of a run under umask {umask:03o}",
        f"all {len(modes)} files (the .safetensors included) {want:o}",
    )
