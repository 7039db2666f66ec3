"""A run folder's metrics: `metrics.jsonl` appended while training and trimmed on resume,
and its `loss.png` plot. A failed write raises `RunWriteError` naming the run folder."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import numpy as np

from trainer.checkpoint import atomic_bytes, write_failure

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
    """metrics.jsonl -> loss.png (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    # held-out rows ("kind": "val") have no training loss
    rows = [r for r in read_rows(run_dir / METRICS) if "loss" in r]
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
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
    title = run_dir.name
    cfg_path = run_dir / "config.json"
    if cfg_path.exists():
        c = json.loads(cfg_path.read_text())["config"]
        title = f"{run_dir.name}: {c['method']} on {c['task']} ({c['preset']} preset)"
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    tmp = run_dir / ".loss.png.tmp.png"
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(run_dir / "loss.png")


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
