"""Two-process DistributedDataParallel on CPU (gloo), launched through torchrun."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from tests.trainer.factory import TINY
from trainer.core.checkpoint import load_checkpoint


@pytest.mark.slow
def test_torchrun_two_processes_gloo(dataset_dir, tmp_path):
    run = tmp_path / "ddp"
    cmd = [
        sys.executable,
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc-per-node",
        "2",
        "-m",
        "trainer.cli",
        str(dataset_dir),
        "--task",
        "fixed_password",
        "--method",
        "naive",
        "--out",
        str(run),
        *TINY,
        "--steps",
        "4",
        "--device",
        "cpu",
    ]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=240, env=env)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.count("trained to step 4") == 1  # only rank 0 reports and writes
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [0, 1, 2, 3]
    assert load_checkpoint(run).meta["data_order"]["world"] == 2
