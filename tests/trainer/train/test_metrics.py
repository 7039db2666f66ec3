"""metrics.jsonl: a row torn by a kill or a full disk never stops a resume or the plot."""

from __future__ import annotations

import json

import pytest

from trainer.train.metrics import loss_figure, plot_loss, read_rows, trim_metrics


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


def test_loss_png_shows_the_held_out_error_beside_the_loss(tmp_path):
    import matplotlib.image

    rows = [{"step": s, "loss": 1.0 / (s + 1)} for s in range(20)]
    rows += [{"step": s, "kind": "val", "val_chunk_mae": 0.5 - 0.01 * s} for s in (5, 10, 19)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    fig = loss_figure(tmp_path)
    assert [ax.get_ylabel() for ax in fig.axes] == ["loss", "val_chunk_mae (action units)"]
    (line,) = fig.axes[1].lines
    assert list(line.get_xdata()) == [5, 10, 19]
    assert list(line.get_ydata()) == pytest.approx([0.45, 0.40, 0.31])
    plot_loss(tmp_path)  # two panels side by side: 10 x 3.5 in at 100 dpi
    assert matplotlib.image.imread(tmp_path / "loss.png").shape[:2] == (350, 1000)


def test_loss_png_of_a_run_without_a_held_out_set_is_the_loss_alone(tmp_path):
    rows = [{"step": s, "loss": 1.0 / (s + 1)} for s in range(5)]
    (tmp_path / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    assert [ax.get_ylabel() for ax in loss_figure(tmp_path).axes] == ["loss"]
