"""A run folder's metrics: `metrics.jsonl` appended while training and trimmed on resume,
and its `loss.png` plot (the loss, and the held-out chunk error beside it). A failed write
raises `RunWriteError` naming the run folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

import numpy as np

from trainer.core.checkpoint import atomic_bytes, write_failure

if TYPE_CHECKING:
    from matplotlib.figure import Figure

METRICS = "metrics.jsonl"


def open_metrics(run_dir: Path) -> IO[str]:
    """`RUN/metrics.jsonl` open for appending."""
    try:
        return open(run_dir / METRICS, "a")
    except OSError as e:
        raise write_failure(run_dir, METRICS, e) from None


def append_row(f: IO[str], run_dir: Path, row: dict[str, Any]) -> None:
    """One metrics row, flushed (so a killed run keeps every row logged before it)."""
    try:
        f.write(json.dumps(row) + "\n")
        f.flush()
    except OSError as e:
        raise write_failure(run_dir, METRICS, e) from None


def plot_loss(run_dir: Path) -> None:
    """metrics.jsonl -> loss.png (`loss_figure`; nothing when no loss was logged yet)."""
    import matplotlib.pyplot as plt

    fig = loss_figure(run_dir)
    if fig is None:
        return
    tmp = run_dir / ".loss.png.tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(run_dir / "loss.png")


def loss_figure(run_dir: Path) -> Figure | None:
    """The run's training loss, and beside it the held-out chunk error (`val_chunk_mae`, the
    validation rows) when the run has one, so a loss that keeps falling while the held-out
    error rises (overfitting) shows at a glance (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_rows = read_rows(run_dir / METRICS)
    rows = [r for r in all_rows if "loss" in r]  # held-out rows have no training loss
    val = [r for r in all_rows if r.get("kind") == "val" and "val_chunk_mae" in r]
    if not rows:
        return None
    fig, axes = plt.subplots(
        1, 2 if val else 1, figsize=(10 if val else 6, 3.5), dpi=100, squeeze=False, sharex=True
    )  # sharex: the same steps under both panels
    ax = axes[0, 0]
    steps = [r["step"] for r in rows]
    losses = np.asarray([r["loss"] for r in rows], dtype=np.float64)
    ax.plot(steps, losses, lw=0.8, alpha=0.4, label="loss")
    # Centered running mean over ~5% of the logged points: a readable trend without lag.
    w = max(1, len(losses) // 20) | 1
    pad = np.pad(losses, w // 2, mode="edge")
    smooth = np.convolve(pad, np.ones(w) / w, mode="valid")
    ax.plot(steps, smooth, lw=1.5, label="smoothed")
    ax.legend(loc="upper right")
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.set_title("training loss", fontsize=9)
    ax.grid(alpha=0.3)
    if val:
        vax = axes[0, 1]
        vax.plot([r["step"] for r in val], [r["val_chunk_mae"] for r in val], "o-", lw=1.2)
        vax.set_xlabel("step")
        vax.set_ylabel("val_chunk_mae (action units)")
        vax.set_title("held-out chunk error (EMA policy)", fontsize=9)
        vax.grid(alpha=0.3)
    title = run_dir.name
    cfg_path = run_dir / "config.json"
    if cfg_path.exists():
        c = json.loads(cfg_path.read_text())["config"]
        title = f"{run_dir.name}: {c['method']} on {c['task']} ({c['preset']} preset)"
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    return fig


def _lines(path: Path) -> list[tuple[str, dict[str, Any]]]:
    """Each row of a metrics.jsonl with its line, less a torn one (a run killed or out of
    disk space mid-write leaves part of its last row)."""
    out = []
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
        except ValueError:
            continue
        if isinstance(row, dict) and isinstance(row.get("step"), int):
            out.append((line, row))
    return out


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a metrics.jsonl (a torn one left out)."""
    return [row for _, row in _lines(path)]


def trim_metrics(path: Path, before_step: int) -> None:
    """Drop the rows of steps >= `before_step` (a resumed run logs them again), and a torn
    row."""
    if not path.exists():
        return
    keep = [line for line, row in _lines(path) if row["step"] < before_step]
    atomic_bytes(path, "".join(line + "\n" for line in keep).encode())
