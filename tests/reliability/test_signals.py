"""Reliability rows 18 and 23 (two runs, dead server): Ctrl-C and SIGTERM give one line, the
summary and 130/143, keeping what was answered; two labelers on one folder pay once.

Every wait is on the event itself (requests seen, a process ending) with a generous ceiling
(`CEILING_S`): on a loaded two-core machine a labeler can take far longer than usual to
start, and a short fixed deadline then fails a correct run. How fast the labeler stopped is
recorded in the figure, not asserted against a wall-clock limit."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

from data_schemas import sidecar as sc
from labeler.cli import main
from tests.reliability.helpers import TASK, answered, make_eps, openai_args
from tests.support.vlm_servers import FakeOpenAIServer

ENV = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[2])}
#: The most any wait here waits for its event; only a hung process gets near it.
CEILING_S = 300.0


def spawn(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "labeler.cli", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )


def wait_for(cond: Callable[[], bool], proc: subprocess.Popen[str] | None = None) -> None:
    """Until `cond()`; returns early if `proc` ends first (the caller's asserts say why)."""
    deadline = time.monotonic() + CEILING_S
    while not cond():
        if proc is not None and proc.poll() is not None:
            return
        assert time.monotonic() < deadline, f"condition not met in {CEILING_S:.0f} s"
        time.sleep(0.02)


def test_row18_sigint_and_sigterm_print_one_line_and_the_summary(
    tmp_path: Path, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 8)  # 32 queries
    cache = tmp_path / "c.sqlite"
    figures = []
    with FakeOpenAIServer(latency_s=0.15) as srv:
        args = [str(eps[0].parent), *openai_args(srv.url, cache, "--concurrency", "2")]
        for sig, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
            start = srv.request_count
            proc = spawn(args)
            wait_for(partial(lambda s: srv.request_count >= s + 6, start), proc)
            assert proc.poll() is None, proc.communicate()
            t0 = time.monotonic()
            proc.send_signal(sig)
            out, err = proc.communicate(timeout=CEILING_S)
            took = time.monotonic() - t0
            lines = err.strip().splitlines()
            assert proc.returncode == code, err
            assert "Traceback" not in err and len(lines) == 1, err
            assert lines[0].startswith(f"bpp-label: interrupted by {sig.name}: stopped sending")
            assert "episodes:" in out and "queries:" in out  # the summary of what was done
            figures.append(f"{sig.name}: exit {code} in {took:.2f} s, {len(lines)} line")
        kept = answered(eps)
        assert kept > 0  # answers received before the signals are in (incomplete) sidecars
        before = srv.request_count
        assert main(args) == 0  # the same command goes on
        resumed = srv.request_count - before
    assert all(sc.load(sc.sidecar_path(e, TASK)).complete for e in eps)
    assert resumed == 32 - kept
    assert resumed > 0  # both runs stopped sending before the work was done
    record_figure(
        18,
        "SIGINT, then SIGTERM, mid-run (8 episodes, concurrency 2)",
        "; ".join(figures) + f" + the summary; {kept} answers kept; the same command "
        f"finished with {resumed} requests (= the {32 - kept} unanswered), 0 tracebacks",
    )


def test_row23_two_labelers_on_one_folder_pay_once(tmp_path: Path, record_figure) -> None:
    eps = make_eps(tmp_path / "eps", 6)  # 24 queries
    with FakeOpenAIServer(latency_s=0.05) as srv:
        # separate caches: only the per-episode lease can keep them from both paying
        runs = [
            spawn([str(eps[0].parent), *openai_args(srv.url, tmp_path / f"c{i}.sqlite")])
            for i in range(2)
        ]
        outs = [p.communicate(timeout=CEILING_S) for p in runs]
        codes = [p.returncode for p in runs]
        sent = srv.request_count
    assert codes == [0, 0], [o[1] for o in outs]
    assert all(sc.load(sc.sidecar_path(e, TASK)).complete for e in eps)
    assert sent == 24
    record_figure(
        23,
        "two bpp-label runs on one folder at once (6 episodes, separate caches)",
        f"both exit 0; {sent} requests for 24 queries (each episode leased by one run)",
    )


def test_row23_a_dead_server_stops_soon_and_names_the_cause(
    tmp_path: Path, capsys, record_figure
) -> None:
    eps = make_eps(tmp_path / "eps", 8)  # 32 queries
    with FakeOpenAIServer() as srv:
        url = srv.url
    t0 = time.monotonic()
    rc = main([str(eps[0].parent), *openai_args(url, None, "--retries", "2")])
    took = time.monotonic() - t0
    cap = capsys.readouterr()
    err = cap.err
    assert rc == 1
    assert "never answered" in err and "Connection refused" in err
    assert not any(sc.sidecar_path(e, TASK).exists() for e in eps)  # nothing answered
    attempts = int(err.split("never answered (")[1].split()[0])
    requests = int(cap.out.split("unknown  (")[1].split()[0])
    # without the stop: 32 queries x 3 attempts = 96; with it, what was in flight at most
    assert attempts <= 3 and requests <= 8 + 2  # one wave + the probe's retries
    record_figure(
        23,
        "dead VLM server (port closed), 8 episodes x 4 queries, --retries 2",
        f"stopped after {requests} attempts in all (every query retrying: up to 96; the "
        f"probe gave up after {attempts}) in {took:.1f} s; the message names 'Connection "
        "refused'; no empty sidecars",
    )
