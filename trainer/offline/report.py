"""What `bpp-eval RUN --offline` reports: the chunk error, its split around keyframes and
the memory probe, as plain JSON-able dicts (pure functions of sampled chunks).

Units: `mae`, `rmse` and `change` are in the action stream's units (m or rad for the sim
tasks); `mae_std` and `change_std` in the training set's action standard deviations (the
normalized units the policy predicts in, comparable across dims and robots).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trainer.offline.metrics import (
    NS,
    abs_mean,
    error_summary,
    mae_by_chunk_step,
    near_keyframes,
    per_dim_mae,
    ratio,
)
from trainer.offline.predict import Chunks


def per_sample(diff: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """(N,) mean |diff| (N, L, A) per sample over its unmasked entries (NaN for none)."""
    n = mask.sum(1) * diff.shape[2]
    s = (np.abs(diff) * mask[..., None]).sum((1, 2))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(n > 0, s / np.maximum(n, 1), np.nan)


def change_summary(ch: Chunks, std: np.ndarray, rows: np.ndarray) -> dict[str, Any]:
    """How much blanking the memory moved the sampled chunk on `rows` (N,) bool: mean
    |pred - blanked| in action units (`change`) and standard deviations (`change_std`)."""
    diff = ch.pred - ch.blanked
    ones = np.ones_like(std)
    n = int(rows.sum())
    if n == 0 or not ch.mask[rows].any():
        return {"samples": n, "change": None, "change_std": None}
    return {
        "samples": n,
        "change": abs_mean(diff, ch.mask, rows, std),
        "change_std": abs_mean(diff, ch.mask, rows, ones),
    }


def build_report(
    ch: Chunks,
    std: np.ndarray,
    episode: np.ndarray,
    keyframes_ns: list[np.ndarray | None],
    t_ns: np.ndarray,
    window_s: float,
    removed: str,
) -> dict[str, Any]:
    """The scores of `ch` (N samples of episodes `episode` (N,) at times `t_ns` (N,) int64
    ns, on each episode's clock; `keyframes_ns[e]` (K,) or None when unknown): overall
    chunk error, near keyframes (within `window_s` s) vs elsewhere, and the memory probe
    (`removed`: what blanking took away, `trainer.offline.predict.memory_removed`)."""
    every = np.ones(episode.shape[0], bool)
    near, far = near_keyframes(t_ns, episode, keyframes_ns, window_s)
    full = error_summary(ch.pred, ch.target, ch.mask, std, every)
    full["mae_per_dim"] = per_dim_mae(ch.pred, ch.target, ch.mask, std)
    full["mae_std_by_chunk_step"] = mae_by_chunk_step(ch.pred, ch.target, ch.mask)
    near_e = error_summary(ch.pred, ch.target, ch.mask, std, near)
    far_e = error_summary(ch.pred, ch.target, ch.mask, std, far)
    return {
        "chunk_error": full,
        "keyframes": {
            "window_s": window_s,
            "episodes_with_keyframes": sum(k is not None for k in keyframes_ns),
            "near": near_e,
            "elsewhere": far_e,
            "near_over_elsewhere": ratio(near_e["mae_std"], far_e["mae_std"]),
        },
        "memory_probe": {
            "removed": removed,
            "samples_with_memory": int(ch.memory.sum()),
            **change_summary(ch, std, every),
            "with_memory": change_summary(ch, std, ch.memory),
            "near": change_summary(ch, std, near),
            "elsewhere": change_summary(ch, std, far),
            "blanked_error": error_summary(ch.blanked, ch.target, ch.mask, std, every),
            "blanked_error_near": error_summary(ch.blanked, ch.target, ch.mask, std, near),
            "blanked_error_elsewhere": error_summary(ch.blanked, ch.target, ch.mask, std, far),
        },
    }


def episode_rows(
    ch: Chunks,
    std: np.ndarray,
    episode: np.ndarray,
    n_episodes: int,
) -> list[dict[str, Any]]:
    """Per episode (index e < `n_episodes`): its samples' chunk error and memory change."""
    out = []
    for e in range(n_episodes):
        rows = episode == e
        err = error_summary(ch.pred, ch.target, ch.mask, std, rows)
        out.append(
            {
                "samples": err["samples"],
                "mae": err["mae"],
                "mae_std": err["mae_std"],
                "change_std": change_summary(ch, std, rows)["change_std"],
            }
        )
    return out


def seconds(t_ns: np.ndarray | None, start_ns: int) -> list[float] | None:
    """Times (K,) int64 ns as seconds since `start_ns`, rounded to ms (None stays None)."""
    if t_ns is None:
        return None
    return [round((int(t) - start_ns) / NS, 3) for t in t_ns]
