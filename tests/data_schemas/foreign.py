"""Episodes written by other tools' own writers, for the tests that read foreign files.

Each writer here is the other tool's: the `mcap` package's `Writer` with its chunk/index/
summary options, `mcap_ros2`, `mcap_ros1` (genpy classes from the vendored generator, as
`mcap convert` and ROS 1 nodes write them), `foxglove-sdk` (protobuf and JSON) and the
`rosbags` writers. Every camera frame is a real JPEG whose pixels encode its time and
camera (`tests.episode_factory.frame_pixels`), so a test can tell the frames apart.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from mcap.writer import CompressionType, IndexType, Writer
from rosbags.typesys import Stores, get_typestore

from tests.episode_factory import frame_pixels

NS = 1_000_000_000
STORE = get_typestore(Stores.ROS2_HUMBLE)
CAMS = ("/cam_left_wrist/image_raw/compressed", "/cam_right_wrist/image_raw/compressed")


def jpeg(t_ns: int, cam: int, size: int = 32) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(frame_pixels(t_ns, cam, size), cv2.COLOR_RGB2BGR))
    assert ok
    return bytes(buf)


def camera_times(duration_s: float = 3.0, hz: float = 10.0) -> list[int]:
    return [round(i * NS / hz) for i in range(int(duration_s * hz) + 1)]


def ros2_msgdef(msgtype: str) -> bytes:
    """The ros2msg schema text of `msgtype` (dependencies appended, as rosbag2 stores it)."""
    text, _ = STORE.generate_msgdef(msgtype, ros_version=2)
    return text.encode()


def _compressed(t_ns: int, data: bytes) -> Any:
    T = STORE.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS)
    return T["sensor_msgs/msg/CompressedImage"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam"),
        format="jpeg",
        data=np.frombuffer(data, np.uint8),
    )


def _joints(t_ns: int) -> Any:
    T = STORE.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS)
    return T["sensor_msgs/msg/JointState"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id=""),
        name=["j0"],
        position=np.array([t_ns / NS]),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def write_mcap_ros2(
    path: Path,
    cams: Sequence[str] = CAMS,
    *,
    extra: dict[str, tuple[str, bytes, bytes]] | None = None,
    **options: Any,
) -> Path:
    """A ROS 2 MCAP written with `mcap.writer.Writer` and `options` (index_types,
    use_chunking, use_summary_offsets, use_statistics, repeat_channels, repeat_schemas,
    chunk_size, compression). Two cameras share one schema; `/joint_states` at 20 Hz.
    `extra`: topic -> (schema name, schema text, one CDR payload) written once at t=0."""
    options.setdefault("compression", CompressionType.NONE)
    with open(path, "wb") as f:
        w = Writer(f, **options)
        w.start(profile="ros2", library="test")
        img = w.register_schema(
            "sensor_msgs/msg/CompressedImage",
            "ros2msg",
            ros2_msgdef("sensor_msgs/msg/CompressedImage"),
        )
        js = w.register_schema(
            "sensor_msgs/msg/JointState", "ros2msg", ros2_msgdef("sensor_msgs/msg/JointState")
        )
        chans = [w.register_channel(c, "cdr", img) for c in cams]
        jc = w.register_channel("/joint_states", "cdr", js)
        for topic, (name, text, payload) in (extra or {}).items():
            sid = w.register_schema(name, "ros2msg", text)
            w.add_message(w.register_channel(topic, "cdr", sid), 0, payload, 0)
        for t in camera_times(hz=20.0):
            w.add_message(
                jc, t, bytes(STORE.serialize_cdr(_joints(t), "sensor_msgs/msg/JointState")), t
            )
            if t % (NS // 10) == 0:
                for ci, ch in enumerate(chans):
                    msg = _compressed(t, jpeg(t, ci))
                    w.add_message(
                        ch, t, bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage")), t
                    )
        w.finish()
    return path


def write_with_mcap_ros2(path: Path, cams: Sequence[str] = CAMS) -> Path:
    """The same episode through `mcap_ros2.writer.Writer` (dicts, its own CDR encoder)."""
    from mcap_ros2.writer import Writer as Ros2Writer

    with open(path, "wb") as f:
        w = Ros2Writer(f)
        img = w.register_msgdef(
            "sensor_msgs/msg/CompressedImage",
            ros2_msgdef("sensor_msgs/msg/CompressedImage").decode(),
        )
        for t in camera_times():
            for ci, cam in enumerate(cams):
                stamp = {"sec": t // NS, "nanosec": t % NS}
                msg = {
                    "header": {"stamp": stamp, "frame_id": "cam"},
                    "format": "jpeg",
                    "data": jpeg(t, ci),
                }
                w.write_message(cam, img, msg, log_time=t, publish_time=t)
        w.finish()
    return path


def write_mcap_ros1(path: Path, cams: Sequence[str] = CAMS) -> Path:
    """A ROS 1-profile MCAP (`ros1msg` schemas, `ros1` messages) from `mcap_ros1`'s writer,
    with genpy classes generated from the ROS 1 definitions (what `mcap convert` keeps)."""
    from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
    from mcap_ros1.writer import Writer as Ros1Writer

    store1 = get_typestore(Stores.ROS1_NOETIC)
    text, _ = store1.generate_msgdef("sensor_msgs/msg/CompressedImage", ros_version=1)
    Img = generate_dynamic("sensor_msgs/CompressedImage", text)["sensor_msgs/CompressedImage"]
    jtext, _ = store1.generate_msgdef("sensor_msgs/msg/JointState", ros_version=1)
    Js = generate_dynamic("sensor_msgs/JointState", jtext)["sensor_msgs/JointState"]
    with open(path, "wb") as f:
        w = Ros1Writer(f)
        for t in camera_times():
            js = Js()
            js.header.stamp.secs, js.header.stamp.nsecs = t // NS, t % NS
            js.name, js.position = ["j0"], [t / NS]
            w.write_message("/joint_states", js, log_time=t, publish_time=t)
            for ci, cam in enumerate(cams):
                m = Img()
                m.header.stamp.secs, m.header.stamp.nsecs = t // NS, t % NS
                m.format, m.data = "jpeg", jpeg(t, ci)
                w.write_message(cam, m, log_time=t, publish_time=t)
        w.finish()
    return path


def write_foxglove(path: Path, encoding: str = "protobuf") -> Path:
    """Foxglove's own schemas through foxglove-sdk: `/cam_wrist` foxglove.CompressedImage
    and `/cam_top` foxglove.RawImage (rgb8). `encoding` "protobuf" uses the SDK's typed
    channels; "json" logs the same messages as JSON (data base64, as Foxglove's JSON
    schemas say)."""
    import base64

    import foxglove
    from foxglove.channels import CompressedImageChannel, RawImageChannel
    from foxglove.messages import CompressedImage, RawImage, Timestamp

    ctx = foxglove.Context()
    with foxglove.open_mcap(path, allow_overwrite=True, context=ctx):
        if encoding == "protobuf":
            comp = CompressedImageChannel("/cam_wrist", context=ctx)
            raw = RawImageChannel("/cam_top", context=ctx)
            for t in camera_times():
                ts = Timestamp(sec=t // NS, nsec=t % NS)
                comp.log(
                    CompressedImage(timestamp=ts, frame_id="w", data=jpeg(t, 0), format="jpeg"),
                    log_time=t,
                )
                px = frame_pixels(t, 1, 32)
                raw.log(
                    RawImage(
                        timestamp=ts,
                        frame_id="t",
                        width=32,
                        height=32,
                        encoding="rgb8",
                        step=96,
                        data=px.tobytes(),
                    ),
                    log_time=t,
                )
        else:

            def schema(name: str) -> foxglove.Schema:
                return foxglove.Schema(name=name, encoding="jsonschema", data=b"{}")

            comp_j = foxglove.Channel(
                "/cam_wrist",
                message_encoding="json",
                schema=schema("foxglove.CompressedImage"),
                context=ctx,
            )
            raw_j = foxglove.Channel(
                "/cam_top", message_encoding="json", schema=schema("foxglove.RawImage"), context=ctx
            )
            for t in camera_times():
                stamp = {"sec": t // NS, "nsec": t % NS}
                comp_j.log(
                    json.dumps(
                        {
                            "timestamp": stamp,
                            "frame_id": "w",
                            "format": "jpeg",
                            "data": base64.b64encode(jpeg(t, 0)).decode(),
                        }
                    ).encode(),
                    log_time=t,
                )
                px = frame_pixels(t, 1, 32)
                raw_j.log(
                    json.dumps(
                        {
                            "timestamp": stamp,
                            "frame_id": "t",
                            "width": 32,
                            "height": 32,
                            "encoding": "rgb8",
                            "step": 96,
                            "data": base64.b64encode(px.tobytes()).decode(),
                        }
                    ).encode(),
                    log_time=t,
                )
    return path


__all__ = ["CompressionType", "IndexType"]


REALSENSE = {
    "/wrist_cam/color/image_raw": "rgb8",
    "/wrist_cam/color/image_raw/compressed": "jpeg",
    "/wrist_cam/depth/image_rect_raw": "16UC1",
    "/wrist_cam/aligned_depth_to_color/image_raw/compressedDepth": "16UC1; compressedDepth png",
}


def write_realsense(path: Path) -> Path:
    """A RealSense-style recording (realsense2_camera + image_transport topics): colour raw
    and `/compressed`, 16UC1 depth and `compressedDepth`, 10 Hz for 2 s, via `mcap`'s Writer."""
    T = STORE.types
    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType.NONE)
        w.start(profile="ros2", library="test")
        ids = {}
        for name in ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"):
            ids[name] = w.register_schema(name, "ros2msg", ros2_msgdef(name))
        chans = {}
        for topic, enc in REALSENSE.items():
            compressed = enc == "jpeg" or "compressedDepth" in enc
            kind = "sensor_msgs/msg/" + ("CompressedImage" if compressed else "Image")
            chans[topic] = (w.register_channel(topic, "cdr", ids[kind]), kind, enc)
        for t in camera_times(2.0):
            stamp = T["builtin_interfaces/msg/Time"](sec=t // NS, nanosec=t % NS)
            hdr = T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
            for _topic, (cid, kind, enc) in chans.items():
                if kind == "sensor_msgs/msg/CompressedImage":
                    data = jpeg(t, 0) if enc == "jpeg" else b"\x00" * 12 + b"\x89PNG\r\n"
                    msg = T[kind](header=hdr, format=enc, data=np.frombuffer(data, np.uint8))
                else:
                    px = (
                        frame_pixels(t, 0, 16) if enc == "rgb8" else np.zeros((16, 16, 2), np.uint8)
                    )
                    msg = T[kind](
                        header=hdr,
                        height=16,
                        width=16,
                        encoding=enc,
                        is_bigendian=0,
                        step=16 * px.shape[2],
                        data=px.reshape(-1),
                    )
                w.add_message(cid, t, bytes(STORE.serialize_cdr(msg, kind)), t)
        w.finish()
    return path
