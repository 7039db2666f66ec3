"""Constructors for the ROS 2 messages the project writes (rosbags' type classes).

Times are ns on the episode clock; headers carry the same stamp as the log time.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from rosbags.typesys import Stores, get_typestore

TYPESTORE = get_typestore(Stores.ROS2_HUMBLE)
_T = TYPESTORE.types

COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"
IMAGE = "sensor_msgs/msg/Image"
JOINT_STATE = "sensor_msgs/msg/JointState"
STRING = "std_msgs/msg/String"
FLOAT64_ARRAY = "std_msgs/msg/Float64MultiArray"


def header(t_ns: int, frame_id: str = "") -> Any:
    stamp = _T["builtin_interfaces/msg/Time"](
        sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
    )
    return _T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame_id)


def compressed_image(t_ns: int, data: bytes, fmt: str = "jpeg", frame_id: str = "") -> Any:
    """A CompressedImage carrying already-encoded `data` (jpeg or png bytes)."""
    return _T[COMPRESSED_IMAGE](
        header=header(t_ns, frame_id), format=fmt, data=np.frombuffer(data, dtype=np.uint8)
    )


def raw_image(t_ns: int, pixels: np.ndarray, encoding: str, frame_id: str = "") -> Any:
    """An Image from `pixels`: (H, W, C) or (H, W) uint8, already in `encoding`'s channel order."""
    h, w = pixels.shape[:2]
    step = (
        pixels.strides[0]
        if pixels.flags.c_contiguous
        else w * (pixels.shape[2] if pixels.ndim == 3 else 1)
    )
    return _T[IMAGE](
        header=header(t_ns, frame_id),
        height=h,
        width=w,
        encoding=encoding,
        is_bigendian=0,
        step=int(step),
        data=np.ascontiguousarray(pixels).reshape(-1).view(np.uint8),
    )


def joint_state(
    t_ns: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
) -> Any:
    return _T[JOINT_STATE](
        header=header(t_ns),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )


def string(text: str) -> Any:
    return _T[STRING](data=text)


def float64_array(values: Sequence[float]) -> Any:
    layout = _T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0)
    return _T[FLOAT64_ARRAY](layout=layout, data=np.asarray(values, dtype=np.float64))
