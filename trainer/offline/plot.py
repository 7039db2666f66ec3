"""The figure of `bpp-eval RUN --offline` (matplotlib, Agg backend): four panels.

1. Per-sample chunk error over each episode's time (up to `MAX_EPISODES` episodes), with
   the change the memory probe made as a dotted line and keyframes as dashed lines.
2. The error along the chunk (chunk step, in steps of the action stream).
3. Bars: error near keyframes, elsewhere and overall, with the full input (blue) and with
   the memory blanked (orange).
4. The first action of each sampled chunk against the recorded action (first episode,
   first `MAX_DIMS` dims), in action units.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

MAX_EPISODES = 4
MAX_DIMS = 3


@dataclass(frozen=True)
class PlotData:
    """What the panels draw. N samples, E episodes, L chunk steps, A action dims.

    `t_s`: (N,) s since the episode's start; `episode`: (N,) int; `err_std`, `change_std`:
    (N,) per-sample error and probe change, in action standard deviations;
    `keyframes_s[e]`: keyframe times, s (None: unknown); `names[e]`: episode names;
    `by_step`: (L,) error per chunk step (None: no sample reaches it); `bars`: label ->
    mean error in action standard deviations (None: no sample); `first_pred`,
    `first_target`: (N, A) first action of each chunk, action units."""

    title: str
    t_s: np.ndarray
    episode: np.ndarray
    err_std: np.ndarray
    change_std: np.ndarray
    keyframes_s: list[list[float] | None]
    names: list[str]
    by_step: list[float | None]
    bars: dict[str, float | None]
    first_pred: np.ndarray
    first_target: np.ndarray
    removed: str


def plot_offline(path: Path, d: PlotData) -> None:
    """Write the four-panel figure of `d` to `path` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, figsize=(11, 7), dpi=100)
    _timeline(axes[0, 0], d)
    _by_step(axes[0, 1], d)
    _bars(axes[1, 0], d)
    _trace(axes[1, 1], d)
    fig.suptitle(d.title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _timeline(ax: Any, d: PlotData) -> None:
    colors = [f"C{i}" for i in range(10)]
    for e in range(min(MAX_EPISODES, len(d.names))):
        rows = d.episode == e
        if not rows.any():
            continue
        c = colors[e % len(colors)]
        ax.plot(d.t_s[rows], d.err_std[rows], color=c, lw=1.2, label=d.names[e])
        if d.removed != "nothing":
            ax.plot(d.t_s[rows], d.change_std[rows], color=c, lw=1.0, ls=":")
        for k in d.keyframes_s[e] or []:
            ax.axvline(k, color=c, ls="--", lw=0.8, alpha=0.6)
    ax.set_xlabel("time in episode (s); dashed: keyframes")
    note = f"; dotted: change with {d.removed} blanked" if d.removed != "nothing" else ""
    ax.set_ylabel("chunk MAE (action std)")
    ax.set_title(f"error per sample{note}", fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)


def _by_step(ax: Any, d: PlotData) -> None:
    ys = [np.nan if v is None else v for v in d.by_step]
    ax.plot(np.arange(len(ys)), ys, marker=".", lw=1.0)
    ax.set_xlabel("chunk step")
    ax.set_ylabel("MAE (action std)")
    ax.set_title("error along the chunk", fontsize=9)
    ax.grid(alpha=0.3)


def _bars(ax: Any, d: PlotData) -> None:
    labels = list(d.bars)
    vals = [np.nan if v is None else v for v in d.bars.values()]
    colors = ["C0" if label.endswith("full") else "C1" for label in labels]
    ax.bar(range(len(labels)), vals, color=colors)
    ax.set_xticks(range(len(labels)), labels, fontsize=7, rotation=15)
    ax.set_ylabel("chunk MAE (action std)")
    ax.set_title("near keyframes vs elsewhere; full input vs memory blanked", fontsize=9)
    ax.grid(alpha=0.3, axis="y")


def _trace(ax: Any, d: PlotData) -> None:
    rows = d.episode == 0
    for j in range(min(MAX_DIMS, d.first_pred.shape[1])):
        c = f"C{j}"
        ax.plot(d.t_s[rows], d.first_target[rows, j], color=c, lw=1.5, alpha=0.5)
        ax.plot(d.t_s[rows], d.first_pred[rows, j], color=c, lw=1.0, ls="--", label=f"dim {j}")
    ax.set_xlabel(f"time in {d.names[0] if d.names else 'episode'} (s)")
    ax.set_ylabel("action (units of the action stream)")
    ax.set_title("first action of each chunk: recorded (solid) vs sampled (dashed)", fontsize=9)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
