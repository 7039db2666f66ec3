"""Decoded frames at the training resolution, memory-mapped, built once per episode camera.

Layout under the cache folder, for each (episode sha256, camera topic, size):
`<sha16>/<topic slug>_<size>.u8` holds (N, size, size, 3) uint8 RGB frames in log-time order
and `<...>.json` records the episode sha256, topic, shape and the frames' log times. The
key includes the episode's sha256 and the JSON is checked against it on every open, so an
edited episode gets a fresh cache and a damaged or partial entry is rebuilt. Files appear
atomically (temp + fsync + rename), the JSON last, so a killed build leaves no valid entry.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from data_schemas.episode import Episode
from data_schemas.errors import EpisodeError
from data_schemas.files import atomic_write

FORMAT = "bpp.frames/1"


@dataclass(frozen=True)
class CachedFrames:
    """One episode camera at one size. `frames`: (N, S, S, 3) uint8 memmap; `times_ns`: (N,)."""

    path: Path
    times_ns: np.ndarray
    frames: np.ndarray
    built: bool

    def __reduce__(self) -> tuple[object, tuple[object, ...]]:
        # DataLoader workers get the file name and map it themselves; pickling the memmap
        # itself would copy every frame into each worker.
        return (_reopen, (self.path, self.times_ns, self.frames.shape, self.built))


def _reopen(path: Path, times_ns: np.ndarray, shape: tuple[int, ...], built: bool) -> CachedFrames:
    frames = np.memmap(path, dtype=np.uint8, mode="r", shape=shape)
    return CachedFrames(path, times_ns, frames, built)


def default_cache_dir(run_dir: Path) -> Path:
    return run_dir.resolve().parent / ".bpp_frame_cache"


def _slug(topic: str) -> str:
    return re.sub(r"[^A-Za-z0-9]+", "_", topic).strip("_") or "camera"


def entry_paths(cache_dir: Path, sha256: str, topic: str, size: int) -> tuple[Path, Path]:
    base = cache_dir / sha256[:16] / f"{_slug(topic)}_{size}"
    return base.with_suffix(".u8"), base.with_suffix(".json")


def _atomic_write(path: Path, data: bytes | np.ndarray) -> None:
    if isinstance(data, np.ndarray):  # written from the array's memory, no copy
        atomic_write(path, np.ascontiguousarray(data).data.cast("B"))
    else:
        atomic_write(path, data)


def _open(
    data_path: Path, meta_path: Path, sha256: str, topic: str, size: int
) -> CachedFrames | None:
    """The cached entry if present and consistent with the episode, else None."""
    try:
        meta = json.loads(meta_path.read_text())
        n = int(meta["count"])
        ok = (
            meta.get("format") == FORMAT
            and meta.get("sha256") == sha256
            and meta.get("topic") == topic
            and meta.get("size") == size
            and data_path.stat().st_size == n * size * size * 3
            and n > 0
        )
        if not ok:
            return None
        times = np.asarray(meta["times_ns"], dtype=np.int64)
        if times.shape != (n,):
            return None
    except (OSError, ValueError, KeyError, TypeError):
        return None
    frames = np.memmap(data_path, dtype=np.uint8, mode="r", shape=(n, size, size, 3))
    return CachedFrames(data_path, times, frames, built=False)


def is_cached(cache_dir: Path, sha256: str, topic: str, size: int) -> bool:
    """Whether a consistent entry for the episode camera at `size` is in the cache."""
    data_path, meta_path = entry_paths(cache_dir, sha256, topic, size)
    return _open(data_path, meta_path, sha256, topic, size) is not None


def resize_rgb(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3) uint8 (INTER_AREA when shrinking)."""
    if rgb.shape[0] == size and rgb.shape[1] == size:
        return np.ascontiguousarray(rgb)
    shrink = rgb.shape[0] > size and rgb.shape[1] > size
    return cv2.resize(
        rgb, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
    )


def _reduce_for(width: int, height: int, size: int) -> int:
    """Largest JPEG decode reduction that still leaves both sides >= size."""
    for r in (8, 4, 2):
        if width // r >= size and height // r >= size:
            return r
    return 1


def cached_frames(
    episode: Episode, sha256: str, topic: str, size: int, cache_dir: Path
) -> CachedFrames:
    """Every frame of `topic` at `size`x`size`, decoded once and memory-mapped afterwards."""
    data_path, meta_path = entry_paths(cache_dir, sha256, topic, size)
    hit = _open(data_path, meta_path, sha256, topic, size)
    if hit is not None:
        return hit
    times = episode.topics[topic].times_ns
    if times.size == 0:
        raise EpisodeError(f"{episode.path}: camera {topic} has no frames; pick another --cameras")
    out = np.empty((times.size, size, size, 3), dtype=np.uint8)
    reduce = 0
    # Fetch in slices so a long episode never holds all its JPEG bytes at once.
    for lo in range(0, times.size, 256):
        sl = [int(t) for t in times[lo : lo + 256]]
        got = episode.frames(topic, sl)
        for j, t in enumerate(sl):
            fr = got[t]
            if not reduce:
                probe = fr.rgb()
                reduce = _reduce_for(probe.shape[1], probe.shape[0], size)
                out[lo + j] = resize_rgb(probe, size)
                continue
            out[lo + j] = resize_rgb(fr.rgb(reduce=reduce) if fr.codec != "raw" else fr.rgb(), size)
    _atomic_write(data_path, out)
    meta = {
        "format": FORMAT,
        "sha256": sha256,
        "topic": topic,
        "size": size,
        "count": int(times.size),
        "episode": str(episode.path),
        "times_ns": [int(t) for t in times],
    }
    _atomic_write(meta_path, json.dumps(meta).encode())
    frames = np.memmap(data_path, dtype=np.uint8, mode="r", shape=out.shape)
    return CachedFrames(data_path, times.copy(), frames, built=True)
