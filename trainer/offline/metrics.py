"""Pure numpy scores of sampled action chunks against recorded ones (`bpp-eval --offline`).

Shapes: N samples, L chunk steps, A action dims. Chunks are normalized (z-scored with the
run's action mean and std, `trainer.data.dataset.Stats`); `std` (A,) turns a normalized
difference into the action stream's own units (m or rad for the sim tasks, whatever the
recording's action topic holds for a lab's robot). Every mean is over the unmasked
(step, dim) entries of the rows it covers, so a chunk cut short by the episode's end
weighs only its real steps, as in the training loss and `val_chunk_mae`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

NS = 1_000_000_000


def _entries(mask: np.ndarray, rows: np.ndarray, dims: int) -> float:
    """Unmasked (step, dim) entries of the `rows` (N,) bool of `mask` (N, L)."""
    return float(mask[rows].sum()) * dims


def abs_mean(diff: np.ndarray, mask: np.ndarray, rows: np.ndarray, std: np.ndarray) -> float:
    """Mean |diff| (diff (N, L, A) normalized) over the unmasked entries of `rows`, scaled
    per dim by `std` (A,) (ones: normalized units). NaN when `rows` cover no entry."""
    n = _entries(mask, rows, diff.shape[2])
    if n == 0:
        return float("nan")
    scaled = np.abs(diff[rows]) * std * mask[rows][..., None]
    return float(scaled.sum() / n)


def error_summary(
    pred: np.ndarray, target: np.ndarray, mask: np.ndarray, std: np.ndarray, rows: np.ndarray
) -> dict[str, Any]:
    """How far `pred` (N, L, A) lies from `target` on `rows` (N,) bool: `samples`, `mae` (in
    action units), `mae_std` (in action standard deviations) and `rmse` (action units);
    None for the errors when `rows` is empty."""
    diff = pred - target
    n = int(rows.sum())
    if n == 0 or _entries(mask, rows, diff.shape[2]) == 0:
        return {"samples": n, "mae": None, "mae_std": None, "rmse": None}
    m = mask[rows][..., None]
    sq = ((diff[rows] * std) ** 2 * m).sum() / _entries(mask, rows, diff.shape[2])
    return {
        "samples": n,
        "mae": abs_mean(diff, mask, rows, std),
        "mae_std": abs_mean(diff, mask, rows, np.ones_like(std)),
        "rmse": float(np.sqrt(sq)),
    }


def per_dim_mae(
    pred: np.ndarray, target: np.ndarray, mask: np.ndarray, std: np.ndarray
) -> list[float]:
    """(A,) mean |pred - target| per action dim, in action units, over all unmasked steps."""
    m = mask[..., None].astype(np.float64)
    n = max(float(mask.sum()), 1.0)
    return [float(x) for x in (np.abs(pred - target) * m).sum((0, 1)) * std / n]


def mae_by_chunk_step(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> list[float | None]:
    """(L,) mean |pred - target| in action standard deviations at each chunk step (how the
    error grows along the chunk); None at a step no sample reaches."""
    m = mask[..., None].astype(np.float64)
    per_step = (np.abs(pred - target) * m).sum((0, 2))
    n = mask.sum(0) * pred.shape[2]
    return [float(s / k) if k else None for s, k in zip(per_step, n, strict=True)]


def near_keyframes(
    t_ns: np.ndarray, episode: np.ndarray, keyframes_ns: list[np.ndarray | None], window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """(near, elsewhere), (N,) bool each: samples at times `t_ns` (N,) int64 of episodes
    `episode` (N,) within `window_s` seconds of one of their episode's keyframes
    (`keyframes_ns[e]` (K,) int64 on the same clock), and samples farther from all. A
    sample of an episode whose keyframes are unknown (None) is in neither."""
    near = np.zeros(t_ns.shape[0], bool)
    known = np.zeros(t_ns.shape[0], bool)
    window_ns = round(window_s * NS)
    for e, kf in enumerate(keyframes_ns):
        rows = episode == e
        if kf is None:
            continue
        known |= rows
        if kf.size:
            dist = np.abs(t_ns[rows, None] - kf[None, :]).min(1)
            near[rows] = dist <= window_ns
    return near, known & ~near


def ratio(a: float | None, b: float | None) -> float | None:
    """a / b, or None when either is missing or b is 0."""
    if a is None or b is None or not b or not np.isfinite(a) or not np.isfinite(b):
        return None
    return float(a / b)


def spread_indices(n: int, k: int) -> np.ndarray:
    """At most `k` indices (k >= 1) spread evenly over [0, n), sorted and distinct."""
    return np.unique(np.linspace(0, n - 1, min(k, n)).round().astype(np.int64))
