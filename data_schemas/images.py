"""Image messages as frames: JPEG bytes passed through untouched, raw pixels decoded on demand.

Supports `sensor_msgs/msg/CompressedImage` (jpeg, png) and `sensor_msgs/msg/Image`
(rgb8, bgr8, mono8, rgba8, bgra8), ROS 1 names too, and Foxglove's `foxglove.CompressedImage`
/ `foxglove.RawImage` (protobuf or JSON; same fields). Depth streams (`16UC1`, `32FC1`,
`compressedDepth`) are image messages but not colour cameras (`is_depth_topic`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Literal

import cv2
import numpy as np

from data_schemas.errors import EpisodeError

COMPRESSED = "sensor_msgs/msg/CompressedImage"
RAW = "sensor_msgs/msg/Image"
FOXGLOVE_COMPRESSED = "foxglove.CompressedImage"
FOXGLOVE_RAW = "foxglove.RawImage"
COMPRESSED_TYPES = (COMPRESSED, FOXGLOVE_COMPRESSED)
RAW_TYPES = (RAW, FOXGLOVE_RAW)
IMAGE_TYPES = COMPRESSED_TYPES + RAW_TYPES
RAW_ENCODINGS = {"rgb8": 3, "bgr8": 3, "mono8": 1, "rgba8": 4, "bgra8": 4}
DEPTH_ENCODINGS = ("16uc1", "32fc1", "mono16")

Codec = Literal["jpeg", "png", "raw"]


@dataclass(frozen=True)
class ImageFrame:
    """One camera frame as recorded.

    `data` is the compressed bytes for jpeg/png, or the pixel rows for raw images (then
    `width`, `height`, `step` and `pixel_format` describe them). `t_ns` is the log time, ns.
    `source` ("<file>: <topic>") names where it came from in decoding errors.
    """

    t_ns: int
    codec: Codec
    data: bytes
    width: int = 0
    height: int = 0
    step: int = 0
    pixel_format: str = ""
    source: str = field(default="", compare=False)

    def rgb(self, reduce: int = 1) -> np.ndarray:
        """Decoded pixels, (H, W, 3) uint8 RGB. `reduce` in {1, 2, 4, 8} decodes JPEG smaller."""
        if self.codec == "raw":
            return _raw_to_rgb(self)
        flag = {
            1: cv2.IMREAD_COLOR,
            2: cv2.IMREAD_REDUCED_COLOR_2,
            4: cv2.IMREAD_REDUCED_COLOR_4,
            8: cv2.IMREAD_REDUCED_COLOR_8,
        }[reduce]
        bgr = cv2.imdecode(np.frombuffer(self.data, np.uint8), flag)
        if bgr is None:
            raise EpisodeError(
                f"{_where(self)}{self.codec} frame at t={self.t_ns} ns does not decode; the "
                "recording is damaged there, or pick another camera with --camera"
            )
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def jpeg(self, max_side: int | None = None, quality: int = 90) -> bytes:
        """JPEG bytes of the frame. Recorded JPEG is returned as is unless it must shrink."""
        if self.codec == "jpeg" and max_side is None:
            return self.data
        img = self.rgb()
        if max_side is not None and max(img.shape[:2]) > max_side:
            s = max_side / max(img.shape[:2])
            img = cv2.resize(
                img,
                (round(img.shape[1] * s), round(img.shape[0] * s)),
                interpolation=cv2.INTER_AREA,
            )
        elif self.codec == "jpeg":
            return self.data  # already small enough: never re-encode recorded JPEG
        return encode_jpeg(img, quality)


def _where(f: ImageFrame) -> str:
    return f"{f.source}: " if f.source else ""


def _raw_to_rgb(f: ImageFrame) -> np.ndarray:
    ch = RAW_ENCODINGS[f.pixel_format]
    row = f.width * ch
    step = f.step or row
    if f.height * step > len(f.data) or step < row:
        raise EpisodeError(
            f"{_where(f)}raw {f.pixel_format} frame at t={f.t_ns} ns: {len(f.data)} bytes, "
            f"expected {f.height}x{step}"
        )
    arr = np.frombuffer(f.data, np.uint8)[: f.height * step].reshape(f.height, step)[:, :row]
    img = arr.reshape(f.height, f.width, ch)
    conv = {
        "rgb8": None,
        "bgr8": cv2.COLOR_BGR2RGB,
        "mono8": cv2.COLOR_GRAY2RGB,
        "rgba8": cv2.COLOR_RGBA2RGB,
        "bgra8": cv2.COLOR_BGRA2RGB,
    }[f.pixel_format]
    return np.ascontiguousarray(img) if conv is None else cv2.cvtColor(img, conv)


def frame_from_msg(msgtype: str, msg: Any, t_ns: int, where: str) -> ImageFrame:
    """An `ImageFrame` from a deserialized image message. Raises `EpisodeError` naming `where`."""
    if msgtype in COMPRESSED_TYPES:
        fmt = str(msg.format).lower()
        if "compresseddepth" in fmt:
            raise EpisodeError(
                f"{where}: a compressedDepth stream (depth, not a colour camera); name a "
                "colour camera with --camera"
            )
        data = bytes(msg.data)
        if "jpeg" in fmt or "jpg" in fmt or data[:2] == b"\xff\xd8":
            return ImageFrame(t_ns, "jpeg", data, source=where)
        if "png" in fmt or data[:4] == b"\x89PNG":
            return ImageFrame(t_ns, "png", data, source=where)
        raise EpisodeError(
            f"{where}: unsupported CompressedImage format {msg.format!r}; supported: jpeg, png"
        )
    if msgtype in RAW_TYPES:
        enc = str(msg.encoding).lower()
        if enc in DEPTH_ENCODINGS:
            raise EpisodeError(
                f"{where}: {msg.encoding} is a depth stream, not a colour camera; name a "
                "colour camera with --camera"
            )
        if enc not in RAW_ENCODINGS:
            raise EpisodeError(
                f"{where}: unsupported Image encoding {msg.encoding!r}; "
                f"supported: {', '.join(RAW_ENCODINGS)}"
            )
        return ImageFrame(
            t_ns,
            "raw",
            bytes(msg.data),
            int(msg.width),
            int(msg.height),
            int(msg.step),
            enc,
            source=where,
        )
    raise EpisodeError(f"{where}: {msgtype} is not an image type")


def encode_jpeg(rgb: np.ndarray, quality: int = 90) -> bytes:
    """JPEG bytes of an (H, W, 3) uint8 RGB image."""
    ok, buf = cv2.imencode(
        ".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality]
    )
    if not ok:
        raise ValueError("JPEG encoding failed")
    return bytes(buf)
