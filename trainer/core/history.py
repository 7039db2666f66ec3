"""Which past moments a sample conditions on: latency-masked keyframes and naive windows.

Pure functions over integer nanosecond times, so they can be property-tested and shared by
the dataset (training) and the policy (inference).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from data_schemas.tasks import Task
from labeler.vlm import capabilities

NS = 1_000_000_000


def latency_mask(keyframe_times_ns: Sequence[int], t_ns: int, delta_ns: int) -> list[int]:
    """K_t^Delta: the keyframes with time <= t - Delta, in their original order.

    `keyframe_times_ns`: keyframe query times, ns. `delta_ns` >= 0: detection latency, ns.
    A keyframe is never returned when it is later than `t_ns - delta_ns`.
    """
    if delta_ns < 0:
        raise ValueError("latency must not be negative")
    limit = t_ns - delta_ns
    return [int(k) for k in keyframe_times_ns if k <= limit]


#: Detection latency Delta of a remote VLM, s: the paper's (Gemini 3 Pro answers in 3-5 s).
VLM_LATENCY_S = 3.0


def default_latency(labelers: Sequence[tuple[str, str | None]]) -> float:
    """Delta for a bpp run whose `--latency` was not given, from the (backend, server) pairs
    that labeled its sidecars (`detector.backend`, `detector.server`): 0 s when every one
    answers on this machine (its online twin answers within a control step), else the
    paper's 3 s for a remote VLM.

    Whether a backend answers locally is its declared capability (`Capabilities.location`):
    the stub and the distilled detector always do; an OpenAI-compatible server does when
    its server is loopback (127.0.0.1, ::1, localhost); a server of None is the provider's
    own endpoint, remote.

    Measured on variable_password (presses 2.4-3.6 s apart): trained and evaluated at 3 s,
    bpp succeeded 0.12; at 0 s, 0.68 (benchmarks/sim_table.py). A 3 s mask there hides the
    newest press at exactly the moment the next button is chosen.
    """
    if labelers and all(capabilities(b).answers_locally(url) for b, url in labelers):
        return 0.0
    return VLM_LATENCY_S


def window_size(horizon_s: float, stride_s: float) -> int:
    """Past frames in a naive window: horizon / stride, rounded (paper table: 25 s / 5 s = 5)."""
    if horizon_s <= 0 or stride_s <= 0:
        raise ValueError("history horizon and stride must be positive")
    return max(1, round(horizon_s / stride_s))


def naive_window(
    t_ns: int, horizon_s: float, stride_s: float, episode_start_ns: int
) -> tuple[np.ndarray, np.ndarray]:
    """Uniformly strided past times before `t_ns`, oldest first.

    Returns `(times_ns, valid)`: (T,) int64 times `t - k * stride` for k = T..1 (T from
    `window_size`), and (T,) bool, False where the time would precede the episode start.
    Invalid times are clamped to `episode_start_ns`, so no returned time ever crosses the
    start; callers must ignore them through `valid`.
    """
    n = window_size(horizon_s, stride_s)
    stride_ns = round(stride_s * NS)
    ks = np.arange(n, 0, -1, dtype=np.int64)
    times = np.int64(t_ns) - ks * np.int64(stride_ns)
    valid = times >= episode_start_ns
    return np.where(valid, times, np.int64(episode_start_ns)), valid


def task_window(
    task: Task, horizon_s: float | None = None, stride_s: float | None = None
) -> tuple[float, float]:
    """The (horizon, stride) in seconds for `task`, with optional overrides."""
    return (
        horizon_s if horizon_s is not None else task.history_horizon_s,
        stride_s if stride_s is not None else task.history_stride_s,
    )


def data_horizon(durations_s: Sequence[float], stride_s: float, quantile: float = 0.9) -> float:
    """A naive window long enough to remember anything the episodes hold, seconds.

    The `quantile` of the episode durations, rounded up to whole strides. The paper's
    per-task table (4 s on the password tasks) is sized for its demos; ours press every
    2.4-3.6 s, so a 4 s window saw at most the last two presses of four and could not
    represent the optimal policy. `durations_s` must not be empty; `stride_s` > 0.
    """
    if stride_s <= 0:
        raise ValueError("history stride must be positive")
    q = float(np.quantile(np.asarray(durations_s, np.float64), quantile, method="higher"))
    return max(1, int(np.ceil(q / stride_s - 1e-9))) * stride_s
