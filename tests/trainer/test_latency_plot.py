"""benchmarks/latency_plot.py: cells pool by Δ (two seeds into one rate), from bpp-eval
JSONs and literal counts alike, and the plot is written."""

from __future__ import annotations

import json
from pathlib import Path

from tests.support.benchmarks import load_benchmark


def _eval(path: Path, latency: float, successes: list[bool]) -> str:
    doc = {"detector": {"latency_s": latency}, "results": [{"success": s} for s in successes]}
    path.write_text(json.dumps(doc))
    return str(path)


def test_evaluations_at_one_latency_pool_and_literals_stand_beside_them(tmp_path, capsys):
    lp = load_benchmark("latency_plot")
    seed0 = _eval(tmp_path / "a.json", 0.0, [True, True, False, True])
    seed1 = _eval(tmp_path / "b.json", 0.0, [False, True, False, False])
    late = _eval(tmp_path / "c.json", 2.0, [False] * 3 + [True])
    out = tmp_path / "plot.png"
    lp.main(["--out", str(out), "--series", "today", "1.7", "2.4", seed0, seed1, late,
             "--series", "dwell", "4.26", "4.83", "0:13/50", "3:8/50"])  # fmt: skip
    printed = capsys.readouterr().out
    assert "| today | 1.70 / 2.40 s | 0 s | 0.50 [" in printed  # 4 of 8, seeds pooled
    assert "| today | 1.70 / 2.40 s | 2 s | 0.25 [" in printed
    assert "| dwell | 4.26 / 4.83 s | 3 s | 0.16 [0.08, 0.29] | 50 |" in printed
    assert out.stat().st_size > 1000 and out.read_bytes()[:4] == b"\x89PNG"
