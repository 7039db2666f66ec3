"""Frames from an MP4 by time, decoding only what the requested times need (PyAV).

The first use of a file demuxes (reads, does not decode) the packets of the span asked for
(one episode's, in a v3 file holding many) to learn where its keyframes are. A request for
several times is served in time order: for each time the decoder either keeps going forward
(when no keyframe lies between the last decoded frame and the time) or seeks to the newest
keyframe at or before it. `frames_decoded` and `seeks` count the work for benchmarks.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from data_schemas.errors import EpisodeError
from data_schemas.readers.common import placeholder

#: Decoder threads per video (0: FFmpeg's choice, about one per core). Worker processes that
#: each decode their own episodes set 1 (`set_decoder_threads`), so N of them use N cores.
_DECODER_THREADS = 0


def set_decoder_threads(n: int) -> None:
    """Decoder threads for the videos this process opens from now on (0: FFmpeg's choice)."""
    global _DECODER_THREADS
    _DECODER_THREADS = max(0, int(n))


def _av() -> Any:
    try:
        import av
    except ImportError:
        raise EpisodeError(
            "reading LeRobot videos needs PyAV; install it with `pip install bpp[formats]`"
        ) from None
    return av


class VideoFile:
    """One MP4 file's first video stream. Times are seconds on the file's clock."""

    def __init__(self, path: Path, from_s: float = 0.0, to_s: float | None = None) -> None:
        """`from_s`/`to_s`: the span of the file the caller reads (one episode of a shared v3
        file), s; the keyframe index and the digest cover only it."""
        self.path = path
        self.from_s = from_s
        self.to_s = to_s
        self._container: Any = None
        self._stream: Any = None
        self._keyframes: np.ndarray | None = None  # (K,) float64, s, sorted
        self._frames: Iterator[Any] | None = None  # current forward pass
        self._last: tuple[float, Any] | None = None  # newest decoded (time, frame)
        self.frames_decoded = 0
        self.seeks = 0

    def _open(self) -> Any:
        if self._container is None:
            av = _av()
            if not self.path.is_file():
                raise EpisodeError(f"{self.path}: missing; copy the dataset again")
            try:
                self._container = av.open(str(self.path))
                self._stream = self._container.streams.video[0]
            except (av.error.FFmpegError, IndexError) as e:
                self.close()
                if (hint := placeholder(self.path)) is not None:
                    raise hint from None
                raise EpisodeError(
                    f"{self.path}: not a readable video ({type(e).__name__}); copy it again"
                ) from None
            # Slice threads only (the default): frame threads would decode packets ahead that
            # every seek throws away, which costs more than it gains at 1 Hz sampling.
            if _DECODER_THREADS:
                self._stream.codec_context.thread_count = _DECODER_THREADS
        return self._container

    def close(self) -> None:
        if self._container is not None:
            self._container.close()
        self._container = None
        self._frames = None
        self._last = None

    @property
    def _tb(self) -> Fraction:
        return Fraction(self._stream.time_base)

    def _packets(self) -> Iterator[Any]:
        """Packets from the keyframe at or before `from_s` until decode time reaches `to_s`
        (a packet's presentation time is never before its decode time, so none in the span
        is missed)."""
        c = self._open()
        tb = float(self._tb)
        c.seek(int(self.from_s / self._tb), stream=self._stream, backward=True, any_frame=False)
        self._frames = None
        self._last = None
        for p in c.demux(self._stream):
            if self.to_s is not None and p.dts is not None and float(p.dts) * tb >= self.to_s:
                break
            if p.size and p.pts is not None:
                yield p

    def keyframes(self) -> np.ndarray:
        """(K,) float64 keyframe times, s (read from packet headers, nothing decoded)."""
        if self._keyframes is None:
            self._open()
            tb = float(self._tb)
            ks = [float(p.pts) * tb for p in self._packets() if p.is_keyframe]
            self._keyframes = np.asarray(sorted(ks), dtype=np.float64)
        return self._keyframes

    def digest(self, h: Any, tol_s: float) -> None:
        """Feed the packets with presentation time in the span to `h` (no decoding)."""
        self._open()
        tb = float(self._tb)
        for p in self._packets():
            t = float(p.pts) * tb
            if t >= self.from_s - tol_s and (self.to_s is None or t < self.to_s - tol_s):
                h.update(int(p.pts).to_bytes(8, "little", signed=True))
                h.update(bytes(p))

    def _seek(self, t_s: float) -> None:
        c = self._open()
        c.seek(int(t_s / self._tb), stream=self._stream, backward=True, any_frame=False)
        self._frames = iter(c.decode(self._stream))
        self._last = None
        self.seeks += 1

    def _next(self) -> tuple[float, Any] | None:
        assert self._frames is not None
        try:
            fr = next(self._frames)
        except StopIteration:
            self._frames = None
            return None
        self.frames_decoded += 1
        t = float(fr.pts * self._tb) if fr.pts is not None else float(fr.time or 0.0)
        self._last = (t, fr)
        return self._last

    def frames_at(self, times_s: Sequence[float], tol_s: float) -> dict[float, np.ndarray]:
        """RGB frames shown at `times_s` (s): the first frame at or after t - tol_s.

        Returns {t: (H, W, 3) uint8}; a time past the last frame is left out.
        """
        av = _av()
        try:
            return self._frames_at(sorted(set(times_s)), tol_s)
        except av.error.FFmpegError as e:
            self.close()
            raise EpisodeError(
                f"{self.path}: video does not decode ({type(e).__name__}); copy it again"
            ) from None

    def _frames_at(self, targets: list[float], tol_s: float) -> dict[float, np.ndarray]:
        keys = self.keyframes()
        out: dict[float, np.ndarray] = {}
        for t in targets:
            last = self._last
            if last is not None and abs(last[0] - t) <= tol_s:
                out[t] = last[1].to_ndarray(format="rgb24")
                continue
            i = int(np.searchsorted(keys, t + tol_s, side="right")) - 1
            key_t = float(keys[max(i, 0)]) if len(keys) else 0.0
            forward = (
                self._frames is not None
                and last is not None
                and last[0] < t - tol_s
                and key_t <= last[0] + tol_s
            )
            if not forward:
                self._seek(key_t)
            while True:
                got = self._next()
                if got is None:
                    break
                if got[0] >= t - tol_s:
                    out[t] = got[1].to_ndarray(format="rgb24")
                    break
        return out
