"""`bpp-view` as a user runs it: errors are one line, the URL is printed and served."""

from __future__ import annotations

import subprocess
import sys
import time
import urllib.request
from pathlib import Path

from tests.support.review_episodes import TASK
from viewer.cli import main


def test_unknown_task_is_a_usage_error(episodes: Path, capsys):
    assert main([str(episodes), "--task", "no_such_task"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no_such_task" in err


def test_a_port_out_of_range_is_a_usage_error(episodes: Path, capsys):
    assert main([str(episodes), "--task", TASK, "--port", "70000"]) == 2
    assert capsys.readouterr().err == "bpp-view: --port 70000: must be 0..65535\n"


def test_folder_without_episodes_is_a_usage_error(tmp_path: Path, capsys):
    assert main([str(tmp_path), "--task", TASK]) == 2
    assert "no episodes found" in capsys.readouterr().err


def test_prints_the_loopback_url_and_serves_the_page(episodes: Path):
    proc = subprocess.Popen(
        [sys.executable, "-m", "viewer.cli", str(episodes), "--task", TASK, "--port", "0"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        url = None
        deadline = time.monotonic() + 60
        assert proc.stdout is not None
        while url is None and time.monotonic() < deadline:
            line = proc.stdout.readline()
            if line.startswith("http://"):
                url = line.strip()
        assert url is not None and url.startswith("http://127.0.0.1:")
        with urllib.request.urlopen(url, timeout=10) as r:
            assert r.status == 200
            assert b"<html" in r.read(4096).lower()
    finally:
        proc.terminate()
        proc.wait(timeout=10)
    assert "warning" not in (proc.stderr.read() if proc.stderr else "")
