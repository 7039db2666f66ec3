"""Camera frames at a time, as JPEG bytes ready to send, with a small LRU cache.

The frame of a camera at time t is the newest one logged at or before t (docs/design.md,
Episodes).
Recorded JPEG is passed through byte for byte; PNG and raw frames are encoded to JPEG once
and cached. A camera whose frame cannot be read shows the reason in its own tile. Readers
are not thread-safe, so each open episode has a lock; several browser tabs on one episode
share it through `EpisodePool`.
"""

from __future__ import annotations

import logging
import textwrap
import threading
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from data_schemas.episode import Episode
from data_schemas.errors import BppError
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.readers import open_episode

log = logging.getLogger(__name__)

#: Frames kept per episode: 3 cameras x ~10 s at 30 Hz of ~40 KB JPEGs is ~36 MB.
DEFAULT_CACHE_FRAMES = 900


@dataclass(frozen=True)
class CameraFrame:
    """One camera's frame at a requested time. `t_ns` is its log time (None: none yet).

    A frame that cannot be read or decoded has `error` (the one-line reason) and, as `jpeg`,
    a tile showing that reason, so one bad camera never blanks the others.
    """

    topic: str
    t_ns: int | None
    jpeg: bytes | None
    error: str | None = None


class LRU:
    """A bytes cache keyed by (topic, t_ns), holding at most `capacity` items."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._d: OrderedDict[tuple[str, int], bytes] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: tuple[str, int]) -> bytes | None:
        with self._lock:
            v = self._d.get(key)
            if v is None:
                self.misses += 1
                return None
            self.hits += 1
            self._d.move_to_end(key)
            return v

    def put(self, key: tuple[str, int], value: bytes) -> None:
        with self._lock:
            self._d[key] = value
            self._d.move_to_end(key)
            while len(self._d) > self.capacity:
                self._d.popitem(last=False)

    def __len__(self) -> int:
        return len(self._d)


def error_tile(topic: str, message: str, size: tuple[int, int] = (320, 240)) -> bytes:
    """A JPEG tile, (W, H) = `size`, that shows why `topic`'s frame cannot be shown."""
    w, h = size
    img = np.full((h, w, 3), 48, np.uint8)
    reason = message.split(f"{topic}: ", 1)[-1]  # the path and topic are in the caption
    lines = [topic[-44:], "", *textwrap.wrap(reason, 44)[:9]]
    for i, line in enumerate(lines):
        cv2.putText(
            img,
            line,
            (8, 20 + 18 * i),
            cv2.FONT_HERSHEY_SIMPLEX,
            0.4,
            (235, 235, 235),
            1,
            cv2.LINE_AA,
        )
    return encode_jpeg(img, 85)


def to_jpeg(frame: ImageFrame) -> bytes:
    """Recorded JPEG as is; other codecs encoded once (quality 90)."""
    return frame.jpeg()


class FrameSource:
    """Frames of one open episode. Thread-safe."""

    def __init__(
        self,
        episode: Episode,
        cache_frames: int = DEFAULT_CACHE_FRAMES,
        to_bytes: Callable[[ImageFrame], bytes] = to_jpeg,
    ) -> None:
        self.episode = episode
        self.to_bytes = to_bytes
        self.cameras: list[str] = episode.image_topics()
        self.lock = threading.Lock()
        self.cache = LRU(cache_frames)
        self._sizes: list[tuple[int, int]] | None = None

    def frame_times(self, topics: Sequence[str], t_ns: int) -> dict[str, int | None]:
        """Log time of the newest frame at or before `t_ns` per topic, ns."""
        return {
            tp: self.episode.frame_time_at(tp, t_ns) if tp in self.episode.topics else None
            for tp in topics
        }

    def frames_at(self, t_ns: int, topics: Sequence[str] | None = None) -> list[CameraFrame]:
        """Each camera's frame at `t_ns` (every image topic unless `topics` is given)."""
        wanted = self.cameras if topics is None else list(topics)
        times = self.frame_times(wanted, t_ns)
        out: dict[str, CameraFrame] = {}
        missing: dict[str, int] = {}
        for tp, ft in times.items():
            if ft is None:
                out[tp] = CameraFrame(tp, None, None)
                continue
            data = self.cache.get((tp, ft))
            if data is None:
                missing[tp] = ft
            else:
                out[tp] = CameraFrame(tp, ft, data)
        if missing:
            with self.lock:
                for tp, ft in missing.items():
                    out[tp] = self._read(tp, ft)
        return [out[tp] for tp in wanted]

    def _read(self, tp: str, ft: int) -> CameraFrame:
        """The frame of `tp` logged at `ft`, read and encoded now (the lock is held)."""
        try:
            data = self.to_bytes(self.episode.frames(tp, [ft])[ft])
        except (BppError, ValueError, cv2.error) as e:  # this camera only: say so in its tile
            msg = str(e).splitlines()[0] if str(e) else type(e).__name__
            log.warning("%s", msg)
            return CameraFrame(tp, ft, error_tile(tp, msg), error=msg)
        self.cache.put((tp, ft), data)
        return CameraFrame(tp, ft, data)

    def frame_sizes(self) -> list[tuple[int, int]]:
        """(width, height) in pixels of each camera's first frame (decoded once)."""
        if self._sizes is None:
            sizes = []
            for cam in self.cameras:
                t = int(self.episode.topics[cam].times_ns[0])
                jpeg = self.frames_at(t, [cam])[0].jpeg
                img = cv2.imdecode(np.frombuffer(jpeg or b"", np.uint8), cv2.IMREAD_COLOR)
                sizes.append((0, 0) if img is None else (img.shape[1], img.shape[0]))
            self._sizes = sizes
        return self._sizes

    def close(self) -> None:
        with self.lock:
            self.episode.close()


class EpisodePool:
    """Open episodes shared by sessions, at most `max_open` at once (least recently used
    ones are closed when nobody holds them)."""

    def __init__(
        self,
        max_open: int = 4,
        cache_frames: int = DEFAULT_CACHE_FRAMES,
        to_bytes: Callable[[ImageFrame], bytes] = to_jpeg,
    ) -> None:
        self.max_open = max_open
        self.cache_frames = cache_frames
        self.to_bytes = to_bytes
        self._lock = threading.Lock()
        self._open: OrderedDict[Path, FrameSource] = OrderedDict()
        self._users: dict[Path, int] = {}

    def acquire(self, path: Path) -> FrameSource:
        """The open episode at `path` (opened now if needed). Raises `EpisodeError`."""
        with self._lock:
            src = self._open.get(path)
            if src is not None:
                self._open.move_to_end(path)
                self._users[path] = self._users.get(path, 0) + 1
                return src
        src = FrameSource(open_episode(path), self.cache_frames, self.to_bytes)
        with self._lock:
            if path in self._open:  # another session opened it meanwhile
                src.close()
                src = self._open[path]
            else:
                self._open[path] = src
            self._users[path] = self._users.get(path, 0) + 1
            self._evict()
        return src

    def release(self, path: Path) -> None:
        with self._lock:
            if self._users.get(path, 0) > 0:
                self._users[path] -= 1
            self._evict()

    def _evict(self) -> None:
        for p in list(self._open):
            if len(self._open) <= self.max_open:
                break
            if self._users.get(p, 0) == 0:
                self._open.pop(p).close()

    def close(self) -> None:
        with self._lock:
            for src in self._open.values():
                src.close()
            self._open.clear()
