"""One camera that cannot be decoded is one message in its own tile; the others still show."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from data_schemas.readers import open_episode
from tests.data_schemas import foreign as F
from viewer.frames import EpisodePool, FrameSource

BAD = "/cam_top/image_raw"


def _yuv_camera(path: Path) -> Path:
    """Two good JPEG wrist cameras and a `yuv422` (UYVY) camera the viewer cannot decode."""
    T = F.STORE.types
    stamp = T["builtin_interfaces/msg/Time"](sec=0, nanosec=0)
    msg = T["sensor_msgs/msg/Image"](
        header=T["std_msgs/msg/Header"](stamp=stamp, frame_id="top"),
        height=4,
        width=4,
        encoding="yuv422",
        is_bigendian=0,
        step=8,
        data=np.zeros(32, np.uint8),
    )
    payload = bytes(F.STORE.serialize_cdr(msg, "sensor_msgs/msg/Image"))
    text = F.ros2_msgdef("sensor_msgs/msg/Image")
    return F.write_mcap_ros2(path, extra={BAD: ("sensor_msgs/msg/Image", text, payload)})


def test_a_camera_that_cannot_be_decoded_shows_its_reason_and_the_others_show(
    tmp_path: Path,
) -> None:
    path = _yuv_camera(tmp_path / "ep.mcap")
    src = FrameSource(open_episode(path))
    assert src.cameras == sorted([*F.CAMS, BAD])
    frames = {f.topic: f for f in src.frames_at(F.NS)}
    for ci, cam in enumerate(F.CAMS):
        assert frames[cam].error is None and frames[cam].jpeg == F.jpeg(F.NS, ci)
    bad = frames[BAD]
    assert bad.error is not None and "yuv422" in bad.error and BAD in bad.error
    assert str(path) in bad.error and "\n" not in bad.error
    tile = cv2.imdecode(np.frombuffer(bad.jpeg or b"", np.uint8), cv2.IMREAD_COLOR)
    assert tile is not None and tile.shape == (240, 320, 3)  # a readable tile, not a blank
    # Every later draw still shows the good cameras (the bad one is not cached as good).
    again = {f.topic: f for f in src.frames_at(2 * F.NS)}
    assert again[F.CAMS[0]].jpeg == F.jpeg(2 * F.NS, 0) and again[BAD].error == bad.error
    assert src.frame_sizes()[src.cameras.index(F.CAMS[0])] == (32, 32)
    src.close()


def test_a_realsense_recording_shows_its_colour_camera_once(tmp_path: Path) -> None:
    path = F.write_realsense(tmp_path / "rs.mcap")
    pool = EpisodePool()
    src = pool.acquire(path)
    assert src.cameras == ["/wrist_cam/color/image_raw/compressed"]
    (frame,) = src.frames_at(F.NS)
    assert frame.error is None and frame.jpeg == F.jpeg(F.NS, 0)
    pool.release(path)
    pool.close()
