"""The start-of-run summary `bpp-train` prints on stdout: what it found and what it picked.

```
bpp-train: 5 of 6 episodes (4 train, 1 held out: ep_2.mcap); 1 skipped, first: ep_5.bag: ...
  cameras: /cam_top/image/compressed, /cam_wrist/image/compressed (15 Hz)
  actions: topic /joint_commands, 4-D at 50 Hz
  proprio: topic /joint_states, 4-D at 50 Hz
  keyframes per episode: 1 to 3 (mean 2.0); latency Delta 3 s
  frame cache: 450 frames, 1.4 MB at 32 px (8 entries decoded now) in /data/.bpp_frame_cache
```

`summary_text` is a pure function of a `StartSummary` (plain data); `start_summary` gathers
one from the datasets the trainer built.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from trainer.data.dataset import TrainingDataset
    from trainer.data.episodes import EpisodeArrays

NS = 1_000_000_000
#: Held-out episodes named in the first line at most.
MAX_NAMED = 4


@dataclass(frozen=True)
class Stream:
    """A vector stream: `name` as the format says it ("topic /action", "column action"),
    `dim` its size, `rate_hz` its median rate over the episodes, Hz."""

    name: str
    dim: int
    rate_hz: float


@dataclass(frozen=True)
class StartSummary:
    """What a run starts from. Episode counts are episodes; `first_skip` is the first
    skipped episode's reason ("" if none); `cameras` are named as the format names them;
    `camera_rate_hz`: the first camera's median rate, Hz; `keyframes`: keyframes per
    training episode (None: the method uses none); `delta_s`: the training latency, s
    (None: no keyframes); `cache_bytes`: bytes of the cached frames the run reads,
    `cache_built`: camera entries decoded by this run (the rest were cached)."""

    found: int
    train: int
    heldout: tuple[str, ...]
    skipped: int
    first_skip: str
    cameras: tuple[str, ...]
    camera_rate_hz: float
    action: Stream
    proprio: Stream
    keyframes: tuple[int, ...] | None
    delta_s: float | None
    image_size: int
    cache_frames: int
    cache_bytes: int
    cache_built: int
    cache_dir: str


def rate_hz(times_ns: np.ndarray) -> float:
    """Mean rate of (N,) int64 ns log times, Hz (0 for fewer than two)."""
    if times_ns.size < 2:
        return 0.0
    return float((times_ns.size - 1) * NS / max(1, int(times_ns[-1] - times_ns[0])))


def _hz(r: float) -> str:
    return f"{r:.3g} Hz"


def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


def _episodes_line(s: StartSummary) -> str:
    used = s.train + len(s.heldout)
    named = ", ".join(s.heldout[:MAX_NAMED]) + (", ..." if len(s.heldout) > MAX_NAMED else "")
    held = f", {len(s.heldout)} held out: {named}" if s.heldout else ", none held out"
    line = f"bpp-train: {used} of {s.found} episodes ({s.train} train{held})"
    if s.skipped:
        line += f"; {s.skipped} skipped, first: {s.first_skip}"
    return line


def _keyframes_line(s: StartSummary) -> str | None:
    if s.keyframes is None:
        return None
    k = np.asarray(s.keyframes or (0,))
    none = int((k == 0).sum())
    line = f"  keyframes per episode: {k.min()} to {k.max()} (mean {k.mean():.1f})"
    if none:
        line += f", none in {none}"
    if s.delta_s is not None:
        line += f"; latency Delta {s.delta_s:g} s"
    return line


def summary_text(s: StartSummary) -> str:
    """The summary as lines of text (no trailing newline)."""
    lines = [
        _episodes_line(s),
        f"  cameras: {', '.join(s.cameras)} ({_hz(s.camera_rate_hz)})",
        f"  actions: {s.action.name}, {s.action.dim}-D at {_hz(s.action.rate_hz)}",
        f"  proprio: {s.proprio.name}, {s.proprio.dim}-D at {_hz(s.proprio.rate_hz)}",
        _keyframes_line(s),
        f"  frame cache: {s.cache_frames} frames, {_size(s.cache_bytes)} at {s.image_size} px "
        f"({s.cache_built} entries decoded now) in {s.cache_dir}",
    ]
    return "\n".join(line for line in lines if line is not None)


def _stream(eps: list[EpisodeArrays], topic: str, vectors: str, times: str) -> Stream:
    first = eps[0]
    name = f"{first.names.noun} {first.names.own.get(topic, topic)}"
    rate = float(np.median([rate_hz(getattr(e, times)) for e in eps]))
    return Stream(name, int(getattr(first, vectors).shape[1]), rate)


def start_summary(
    ds: TrainingDataset, val: TrainingDataset | None, skipped: list[str], cache_dir: Path
) -> str:
    """The summary of a run about to train on `ds` (held out: `val`), having skipped the
    episodes of `skipped` (one line each)."""
    held = list(val.eps) if val is not None else []
    eps = [*ds.eps, *held]
    first, cfg = eps[0], ds.cfg
    cams = tuple(first.names.own.get(c, c) for c in first.sources.cameras)
    entries = [c for e in eps for c in e.cameras]
    return summary_text(
        StartSummary(
            found=len(eps) + len(skipped),
            train=len(ds.eps),
            heldout=tuple(e.path.name for e in held),
            skipped=len(skipped),
            first_skip=skipped[0] if skipped else "",
            cameras=cams or ("none",),
            camera_rate_hz=float(np.median([rate_hz(e.cameras[0].times_ns) for e in eps])),
            action=_stream(eps, first.sources.action, "actions", "action_times"),
            proprio=_stream(eps, first.sources.proprio, "proprio", "proprio_times"),
            keyframes=tuple(int(e.keyframes_ns.size) for e in ds.eps)
            if cfg.needs.keyframes
            else None,
            delta_s=cfg.latency_s if cfg.needs.keyframes else None,
            image_size=cfg.image_size,
            cache_frames=sum(int(c.frames.shape[0]) for c in entries),
            cache_bytes=sum(int(c.frames.nbytes) for c in entries),
            cache_built=sum(c.built for c in entries),
            cache_dir=str(cache_dir),
        )
    )
