"""metrics.jsonl: a row torn by a kill or a full disk never stops a resume or the plot."""

from __future__ import annotations

import json

from trainer.metrics import plot_loss, read_rows, trim_metrics


def test_a_torn_last_row_is_dropped_by_the_resume_trim_and_the_plot(tmp_path):
    rows = [{"step": s, "loss": 1.0 / (s + 1)} for s in range(4)]
    text = "".join(json.dumps(r) + "\n" for r in rows) + '{"step": 4, "lo'
    (tmp_path / "metrics.jsonl").write_text(text)
    assert read_rows(tmp_path / "metrics.jsonl") == rows
    plot_loss(tmp_path)
    assert (tmp_path / "loss.png").stat().st_size > 0
    trim_metrics(tmp_path / "metrics.jsonl", 3)
    kept = (tmp_path / "metrics.jsonl").read_text()
    assert kept == "".join(json.dumps(r) + "\n" for r in rows[:3])
