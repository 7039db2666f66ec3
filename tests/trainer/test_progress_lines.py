"""`bpp-train ... > log 2>&1`: the log has a progress line per `log_every` steps, and one
for the episodes loaded into the frame cache, each with the rate and the time left."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

from tests.trainer.factory import TINY

ROOT = Path(__file__).resolve().parents[2]


def test_a_log_file_gets_a_line_per_log_every_steps(dataset_dir: Path, tmp_path: Path) -> None:
    log = tmp_path / "train.log"
    flags = [*TINY, "--log-every", "2", "--steps", "6", "--ckpt-every", "3"]
    argv = [str(dataset_dir), "--task", "fixed_password", "--method", "bpp", "--threads", "1"]
    argv += ["--out", str(tmp_path / "run"), "--val-fraction", "0.34", *flags]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    with open(log, "w") as f:  # a file, not a terminal: lines, not a bar
        rc = subprocess.call(
            [sys.executable, "-m", "trainer.cli", *argv],
            stdout=f,
            stderr=subprocess.STDOUT,
            cwd=ROOT,
            env=env,
            timeout=600,
        )
    text = log.read_text()
    assert rc == 0, text[-3000:]
    steps = re.findall(r"^bpp-train: step (\d+)/6 loss [\d.]+ lr \S+(.*)$", text, re.M)
    # metrics rows are logged at steps 0, 2, 4 and the last: done counts 1, 3, 5, 6
    assert [int(s) for s, _ in steps] == [1, 3, 5, 6]
    assert all(" | " in rest and ("ETA" in rest or "took" in rest) for _, rest in steps)
    # the held-out error measured at the step-3 checkpoint shows in the lines after it
    assert "val_chunk_mae" not in steps[0][1] and "val_chunk_mae" in steps[2][1]
    assert re.search(r"^bpp-train: episode 3/3 loaded, 3 decoded into the frame cache", text, re.M)
    assert "\r" not in text  # no bar redraws in a file
