"""The compressed frames of one episode's span of an MP4, as Foxglove plays them.

Packets are copied, never decoded or re-encoded: H.264/H.265 become Annex B (with the
parameter sets on keyframes, FFmpeg's `*_mp4toannexb` filter), AV1 stays in the low-overhead
OBU format with the sequence header put in front of keyframes that lack one, VP9 as is.
A codec Foxglove does not play, or a stream whose frames are reordered (B-frames, which
Foxglove cannot show), gives None and the caller writes JPEG images instead.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

from labeler.foxglove import VIDEO_FORMATS

_AV1_SEQUENCE_HEADER = 1


@dataclass(frozen=True)
class VideoPacket:
    """One frame: presentation time on the file's clock (`t_s`, s) and its bytes."""

    t_s: float
    data: bytes
    keyframe: bool


def _leb128(buf: bytes, i: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, i


def av1_obu_types(data: bytes) -> list[int]:
    """The OBU types in a low-overhead AV1 temporal unit (every OBU has a size field)."""
    types, i = [], 0
    while i < len(data):
        header = data[i]
        types.append((header >> 3) & 0x0F)
        i += 2 if header & 0x04 else 1  # extension byte
        if not header & 0x02:  # no size field: the OBU runs to the end
            break
        size, i = _leb128(data, i)
        i += size
    return types


def _av1_config_obus(extradata: bytes | None) -> bytes:
    """The configOBUs (sequence header) of an `av1C` record (4-byte header, marker bit set)."""
    if not extradata:
        return b""
    return extradata[4:] if extradata[0] & 0x80 else extradata


def span_packets(
    path: Path, from_s: float, to_s: float | None, tol_s: float
) -> tuple[str, list[VideoPacket]] | None:
    """(Foxglove format, the packets shown in [from_s, to_s)) of the file's first video stream,
    starting at the keyframe at or before `from_s`; None when Foxglove cannot play it."""
    import av

    with av.open(str(path)) as c:
        stream = c.streams.video[0]
        fmt = VIDEO_FORMATS.get(stream.codec_context.codec.canonical_name)
        if fmt is None:
            return None
        tb = Fraction(stream.time_base or Fraction(1, 1))
        bsf: Any = None
        if fmt in ("h264", "h265"):
            from av.bitstream import BitStreamFilterContext

            name = "h264_mp4toannexb" if fmt == "h264" else "hevc_mp4toannexb"
            bsf = BitStreamFilterContext(name, stream)
        seq = _av1_config_obus(stream.codec_context.extradata) if fmt == "av1" else b""
        c.seek(int(from_s / tb), stream=stream, backward=True, any_frame=False)
        out: list[VideoPacket] = []
        started = False
        last_pts: int | None = None
        for p in _filtered(c.demux(stream), bsf):
            if p.pts is None or not p.size:
                continue
            t = float(p.pts * tb)
            if to_s is not None and t >= to_s - tol_s:
                break
            if not started:
                if not p.is_keyframe:
                    continue
                started = True
            if last_pts is not None and p.pts <= last_pts:
                return None  # reordered frames: Foxglove plays no B-frames
            last_pts = p.pts
            data = bytes(p)
            if fmt == "av1" and p.is_keyframe and _AV1_SEQUENCE_HEADER not in av1_obu_types(data):
                data = seq + data
            out.append(VideoPacket(t, data, bool(p.is_keyframe)))
        return fmt, out


def _filtered(packets: Iterator[Any], bsf: Any) -> Iterator[Any]:
    if bsf is None:
        yield from packets
        return
    for p in packets:
        if p.size:
            yield from bsf.filter(p)
    yield from bsf.filter(None)
