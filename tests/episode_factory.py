"""Tiny real episodes for tests, written with the real writers of every supported format.

`write_episode(path, fmt, spec)` writes a sim-like episode: cameras (JPEG, PNG or raw
pixels), `/joint_states`, `/action` and `/bpp/ground_truth` whose signal is true during
`spec.events`. Each frame's pixels encode its time, so every frame has distinct bytes.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from data_schemas import messages as M
from data_schemas.writer import McapEpisodeWriter

Format = Literal["mcap", "bag1", "bag2_sqlite", "bag2_mcap"]
FORMATS: tuple[Format, ...] = ("mcap", "bag1", "bag2_sqlite", "bag2_mcap")
NS = 1_000_000_000


@dataclass(frozen=True)
class EpisodeSpec:
    duration_s: float = 6.0
    cameras: tuple[str, ...] = ("/cam_wrist/image/compressed", "/cam_top/image/compressed")
    camera_hz: float = 10.0
    #: "jpeg", "png", or a raw Image encoding (rgb8, bgr8, mono8, rgba8, bgra8)
    image_format: str = "jpeg"
    size: int = 32
    state_hz: float = 50.0
    signal: str | None = "drawer_open"
    #: (start_s, end_s) intervals when the signal is true
    events: tuple[tuple[float, float], ...] = ((1.5, 3.0),)
    camera_offset_s: float = 0.0
    #: varies the pixels, so episodes written with different seeds share no frame
    seed: int = 0
    #: topics the commanded joint targets are written on (each gets the same messages)
    action_topics: tuple[str, ...] = ("/action",)


def frame_pixels(t_ns: int, cam_index: int, size: int, seed: int = 0) -> np.ndarray:
    """(size, size, 3) uint8 RGB whose content depends on time, camera and seed."""
    yy, xx = np.mgrid[0:size, 0:size]
    phase = (t_ns / NS) * 3.0 + cam_index + seed * 0.37
    img = np.stack(
        [
            (xx * 7 + phase * 40) % 256,
            (yy * 5 + phase * 20) % 256,
            np.full_like(xx, (cam_index * 80 + int(phase * 10)) % 256),
        ],
        axis=-1,
    ).astype(np.uint8)
    # Stamp time, seed and camera into the first row so no two frames share bytes (the
    # pattern above repeats every few seconds; caches and request sharing must not see
    # repeats where a real camera would have none).
    stamp = np.frombuffer(
        t_ns.to_bytes(8, "little") + seed.to_bytes(2, "little") + bytes([cam_index]), np.uint8
    )
    n = min(size, stamp.size)
    img[0, :n, 0] = stamp[:n]
    return img


def signal_at(spec: EpisodeSpec, t_s: float) -> bool:
    return any(a <= t_s < b for a, b in spec.events)


def _image_msg(store: Any, t_ns: int, rgb: np.ndarray, fmt: str, ros1: bool) -> tuple[str, Any]:
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS)
    hdr = (
        T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="cam")
        if ros1
        else T["std_msgs/msg/Header"](stamp=stamp, frame_id="cam")
    )
    if fmt in ("jpeg", "png"):
        ext = ".jpg" if fmt == "jpeg" else ".png"
        ok, buf = cv2.imencode(ext, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        assert ok
        msg = T[M.COMPRESSED_IMAGE](header=hdr, format=fmt, data=np.frombuffer(buf, np.uint8))
        return M.COMPRESSED_IMAGE, msg
    conv = {
        "rgb8": None,
        "bgr8": cv2.COLOR_RGB2BGR,
        "mono8": cv2.COLOR_RGB2GRAY,
        "rgba8": cv2.COLOR_RGB2RGBA,
        "bgra8": cv2.COLOR_RGB2BGRA,
    }[fmt]
    px = rgb if conv is None else cv2.cvtColor(rgb, conv)
    px = np.ascontiguousarray(px)
    ch = 1 if px.ndim == 2 else px.shape[2]
    msg = T[M.IMAGE](
        header=hdr,
        height=px.shape[0],
        width=px.shape[1],
        encoding=fmt,
        is_bigendian=0,
        step=px.shape[1] * ch,
        data=px.reshape(-1),
    )
    return M.IMAGE, msg


def _joint_msg(store: Any, t_ns: int, pos: list[float], ros1: bool) -> Any:
    T = store.types
    stamp = T["builtin_interfaces/msg/Time"](sec=t_ns // NS, nanosec=t_ns % NS)
    hdr = (
        T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id="")
        if ros1
        else T["std_msgs/msg/Header"](stamp=stamp, frame_id="")
    )
    return T[M.JOINT_STATE](
        header=hdr,
        name=["x", "y", "z", "grip"],
        position=np.asarray(pos, np.float64),
        velocity=np.zeros(0),
        effort=np.zeros(0),
    )


def episode_messages(
    spec: EpisodeSpec, store: Any, ros1: bool = False
) -> list[tuple[str, str, int, Any]]:
    """All messages of the episode as (topic, msgtype, t_ns, msg), in time order."""
    out: list[tuple[str, str, int, Any]] = []
    end = spec.duration_s
    n_cam = int(end * spec.camera_hz)
    for ci, cam in enumerate(spec.cameras):
        for i in range(n_cam):
            t = round((i / spec.camera_hz + spec.camera_offset_s) * NS)
            if t > end * NS:
                break
            msgtype, msg = _image_msg(
                store, t, frame_pixels(t, ci, spec.size, spec.seed), spec.image_format, ros1
            )
            out.append((cam, msgtype, t, msg))
    for i in range(int(end * spec.state_hz) + 1):
        t = round(i / spec.state_hz * NS)
        pos = [np.sin(i / 50), np.cos(i / 50), 0.1 * i / 50, float(signal_at(spec, t / NS))]
        out.append(("/joint_states", M.JOINT_STATE, t, _joint_msg(store, t, pos, ros1)))
        for topic in spec.action_topics:
            out.append((topic, M.JOINT_STATE, t, _joint_msg(store, t, pos, ros1)))
        if spec.signal:
            rec = {"signals": {spec.signal: signal_at(spec, t / NS)}, "oracle": [0.0, 1.0]}
            out.append(
                ("/bpp/ground_truth", M.STRING, t, store.types[M.STRING](data=json.dumps(rec)))
            )
    out.sort(key=lambda m: m[2])
    return out


def write_episode(path: Path, fmt: Format = "mcap", spec: EpisodeSpec | None = None) -> Path:
    """Write an episode at `path` (a file for mcap/bag1, a folder for bag2_*)."""
    spec = spec or EpisodeSpec()
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "mcap":
        msgs = episode_messages(spec, M.TYPESTORE)
        with McapEpisodeWriter(path) as w:
            for topic, msgtype, t, msg in msgs:
                w.write(topic, msgtype, t, msg)
            w.write_metadata("bpp.episode", {"task": "test", "sim": "true"})
        return path
    if fmt == "bag1":
        store = get_typestore(Stores.ROS1_NOETIC)
        msgs = episode_messages(spec, store, ros1=True)
        with Writer1(path) as w:
            conns: dict[str, Any] = {}
            for topic, msgtype, t, msg in msgs:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, msgtype, typestore=store)
                w.write(conns[topic], t, store.serialize_ros1(msg, msgtype))
        return path
    store = get_typestore(Stores.ROS2_HUMBLE)
    plugin = StoragePlugin.SQLITE3 if fmt == "bag2_sqlite" else StoragePlugin.MCAP
    msgs = episode_messages(spec, store)
    with Writer2(path, version=9, storage_plugin=plugin) as w:
        conns = {}
        for topic, msgtype, t, msg in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], t, store.serialize_cdr(msg, msgtype))
    return path


def episode_path(folder: Path, name: str, fmt: Format) -> Path:
    suffix = {"mcap": ".mcap", "bag1": ".bag", "bag2_sqlite": "", "bag2_mcap": ""}[fmt]
    return folder / f"{name}{suffix}"
