"""MCAP files from other writers: every camera of every
index layout, ROS 1-profile MCAP, a schema that cannot be parsed, Foxglove's image schemas.

Each file is written by the other tool's own writer (`tests.data_schemas.foreign`); a frame
read back must be the very JPEG bytes the writer stored for that camera and time.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from data_schemas.errors import EpisodeError
from data_schemas.readers import open_episode
from data_schemas.readers.mcap_file import McapFileReader
from tests.data_schemas import foreign as F
from tests.episode_factory import frame_pixels

NS = F.NS
LAYOUTS: dict[str, dict[str, Any]] = {
    "chunked+message indexes": {},
    "no message index (IndexType.NONE)": {"index_types": F.IndexType.NONE},
    "chunk index only (fastwrite)": {"index_types": F.IndexType.CHUNK},
    "unchunked": {"use_chunking": False},
    "no summary offsets or statistics": {"use_summary_offsets": False, "use_statistics": False},
    "channels and schemas not repeated": {"repeat_channels": False, "repeat_schemas": False},
    "not repeated, no index": {
        "repeat_channels": False,
        "repeat_schemas": False,
        "index_types": F.IndexType.NONE,
    },
    "zstd, 4 KiB chunks, no index": {
        "compression": F.CompressionType.ZSTD,
        "chunk_size": 4096,
        "index_types": F.IndexType.NONE,
    },
}


def _chunk_reads(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    calls: list[int] = []
    orig = McapFileReader._chunk_data

    def spy(self: McapFileReader, n: int) -> bytes:
        calls.append(n)
        return orig(self, n)

    monkeypatch.setattr(McapFileReader, "_chunk_data", spy)
    return calls


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_every_camera_of_every_index_layout_reads_its_own_frames(
    tmp_path: Path, layout: str
) -> None:
    path = F.write_mcap_ros2(tmp_path / "ep.mcap", **LAYOUTS[layout])
    with open_episode(path) as ep:
        assert ep.image_topics() == sorted(F.CAMS)
        assert ep.select_cameras(["wrist"]) == sorted(F.CAMS)
        for cam in F.CAMS:
            info = ep.topics[cam]
            assert info.msgtype == "sensor_msgs/msg/CompressedImage" and info.count == 31
        assert ep.topics["/joint_states"].count == 61
        for ci, cam in enumerate(F.CAMS):
            t = ep.frame_time_at(cam, 2_050_000_000)
            assert t == 2 * NS
            assert ep.frames(cam, [t])[t].data == F.jpeg(t, ci)


def test_indexed_foreign_file_is_indexed_without_reading_a_chunk(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = F.write_with_mcap_ros2(tmp_path / "ep.mcap")
    calls = _chunk_reads(monkeypatch)
    with open_episode(path) as ep:
        assert calls == []
        t = int(ep.topics[F.CAMS[1]].times_ns[7])
        assert ep.frames(F.CAMS[1], [t])[t].data == F.jpeg(t, 1)
        assert len(calls) == 1


def test_a_file_without_message_indexes_still_fetches_only_the_chunks_it_needs(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = F.write_mcap_ros2(tmp_path / "ep.mcap", index_types=F.IndexType.CHUNK, chunk_size=8192)
    calls = _chunk_reads(monkeypatch)
    with open_episode(path) as ep:
        n_chunks = len(set(calls))
        assert n_chunks > 5  # indexing walked each chunk once
        calls.clear()
        t = 2 * NS
        assert ep.frames(F.CAMS[0], [t])[t].data == F.jpeg(t, 0)
        assert len(calls) == 1


def test_ros1_profile_mcap_reads_ros1_messages(tmp_path: Path) -> None:
    path = F.write_mcap_ros1(tmp_path / "converted.mcap")
    with open_episode(path) as ep:
        assert ep.image_topics() == sorted(F.CAMS)
        for ci, cam in enumerate(F.CAMS):
            t = int(ep.topics[cam].times_ns[12])
            assert ep.frames(cam, [t])[t].data == F.jpeg(t, ci)
        (_, js), *_ = list(ep.reader.iter_topic("/joint_states"))[5:6]
        assert js.header.seq == 0 and list(js.name) == ["j0"]
        assert js.position[0] == pytest.approx(0.5)


def test_a_schema_that_cannot_be_parsed_costs_only_its_topic(tmp_path: Path) -> None:
    # A Jazzy service-event schema rosbags cannot parse, on its own topic.
    bad = ("example_interfaces/srv/AddTwoInts_Event", b"int64[<=1 broken\n", b"\x00\x01\x00\x00")
    path = F.write_mcap_ros2(tmp_path / "jazzy.mcap", extra={"/add/_service_event": bad})
    with open_episode(path) as ep:
        assert ep.topics["/add/_service_event"].count == 1
        assert ep.image_topics() == sorted(F.CAMS)
        t = 1 * NS
        assert ep.frames(F.CAMS[0], [t])[t].data == F.jpeg(t, 0)
        with pytest.raises(EpisodeError) as err:
            ep.reader.fetch("/add/_service_event", [0])
    msg = str(err.value)
    assert str(path) in msg and "/add/_service_event" in msg and "\n" not in msg


@pytest.mark.parametrize("encoding", ["protobuf", "json"])
def test_foxglove_compressed_and_raw_images_are_cameras(tmp_path: Path, encoding: str) -> None:
    path = F.write_foxglove(tmp_path / "fox.mcap", encoding)
    with open_episode(path) as ep:
        assert ep.image_topics() == ["/cam_top", "/cam_wrist"]
        assert ep.topics["/cam_wrist"].msgtype == "foxglove.CompressedImage"
        t = int(ep.topics["/cam_wrist"].times_ns[9])
        assert ep.frames("/cam_wrist", [t])[t].data == F.jpeg(t, 0)
        raw = ep.frames("/cam_top", [t])[t]
        assert raw.codec == "raw"
        assert np.array_equal(raw.rgb(), frame_pixels(t, 1, 32))


def test_depth_streams_and_duplicate_transports_are_not_colour_cameras(tmp_path: Path) -> None:
    path = F.write_realsense(tmp_path / "realsense.mcap")
    depth = "/wrist_cam/aligned_depth_to_color/image_raw/compressedDepth"
    with open_episode(path) as ep:
        assert ep.all_image_topics() == sorted(F.REALSENSE)
        # One variant of the colour camera (compressed preferred), no depth stream.
        assert ep.image_topics() == ["/wrist_cam/color/image_raw/compressed"]
        assert ep.select_cameras(["wrist"]) == ["/wrist_cam/color/image_raw/compressed"]
        # Named with --camera, a depth topic is taken; its frames say what they are.
        assert ep.select_cameras(["wrist"], [depth, depth]) == [depth]
        with pytest.raises(EpisodeError) as err:
            ep.frames(depth, [0])
        assert str(path) in str(err.value) and depth in str(err.value)
        assert "compressedDepth" in str(err.value) and "--camera" in str(err.value)
        raw = "/wrist_cam/depth/image_rect_raw"
        with pytest.raises(EpisodeError, match="16UC1 is a depth stream"):
            ep.frames(raw, [0])
        with pytest.raises(EpisodeError, match=r"not colour cameras: .*depth"):
            ep.select_cameras(["top"])


def test_two_channels_on_one_topic_are_one_topic(tmp_path: Path) -> None:
    # A camera node restarted mid-recording: the writer opens a second channel on the topic.
    cam = F.CAMS[0]
    path = F.write_mcap_ros2(tmp_path / "ep.mcap", cams=[cam, cam])
    with open_episode(path) as ep:
        assert ep.topics[cam].count == 62  # both channels' frames
        t = 2 * NS
        assert ep.frames(cam, [t])[t].data in (F.jpeg(t, 0), F.jpeg(t, 1))


def test_a_frame_that_does_not_decode_names_file_and_topic(tmp_path: Path) -> None:
    T = F.STORE.types
    msg = T["sensor_msgs/msg/CompressedImage"](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="c"
        ),
        format="png",
        data=np.frombuffer(b"\x89PNG\r\n\x1a\n-cut-short", np.uint8),
    )
    cdr = bytes(F.STORE.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage"))
    schema = F.ros2_msgdef("sensor_msgs/msg/CompressedImage")
    extra = {"/cam_top/image/compressed": ("sensor_msgs/msg/CompressedImage", schema, cdr)}
    path = F.write_mcap_ros2(tmp_path / "ep.mcap", extra=extra)
    with open_episode(path) as ep:
        frame = ep.frames("/cam_top/image/compressed", [0])[0]
        with pytest.raises(EpisodeError) as err:
            frame.rgb()
    assert f"{path}: /cam_top/image/compressed: png frame at t=0 ns" in str(err.value)
