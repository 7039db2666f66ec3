"""A run folder's metrics: `metrics.jsonl` trimmed on resume, and its `loss.png` plot."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from trainer.checkpoint import atomic_bytes


def plot_loss(run_dir: Path) -> None:
    """metrics.jsonl -> loss.png (matplotlib, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [
        r
        for r in (
            json.loads(line)
            for line in (run_dir / "metrics.jsonl").read_text().splitlines()
            if line
        )
        if "loss" in r  # held-out rows ("kind": "val") have no training loss
    ]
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


def trim_metrics(path: Path, before_step: int) -> None:
    """Drop the rows of steps >= `before_step` (a resumed run logs them again)."""
    if not path.exists():
        return
    keep = [
        line
        for line in path.read_text().splitlines()
        if line and json.loads(line)["step"] < before_step
    ]
    atomic_bytes(path, "".join(line + "\n" for line in keep).encode())
