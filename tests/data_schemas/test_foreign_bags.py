"""ROS 1 bags and ROS 2 bag folders written by other tools, read as their own writers meant.

Public rosbag2 test bags (`resources/README.md`) and bags written here with `rosbags`'
writers carrying real JPEG frames.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag1.reader import Reader as Reader1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_typestore

from data_schemas.errors import EpisodeError
from data_schemas.readers import discover_items, open_episode
from data_schemas.readers.rosbag2_folder import Bag2FolderReader
from labeler.cli import main as label_main
from tests.data_schemas import foreign as F
from tests.episode_factory import EpisodeSpec, episode_messages

RESOURCES = Path(__file__).parent / "resources" / "rosbag2"
NS = F.NS
TASK = "drawer_search"


def _copy(name: str, dest: Path) -> Path:
    return Path(shutil.copytree(RESOURCES / name, dest / name))


def test_foxy_sqlite3_bag_without_definitions_reads_with_an_assumed_distribution(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    bag = _copy("foxy_talker_sqlite3", tmp_path)
    with open_episode(bag) as ep:
        # metadata.yaml's QoS strings differ from the storage's: all 10 are read anyway.
        assert ep.topics["/topic"].count == 10 and ep.topics["/rosout"].count == 10
        t = int(ep.topics["/topic"].times_ns[3])
        assert ep.reader.fetch("/topic", [t])[t].data == "Hello, world! 3"
        assert ep.metadata("bpp.reader") == {"assumed_definitions": "ros2_foxy"}
    assert "assumed ROS 2 foxy" in caplog.text and "no message definitions" in caplog.text


def test_bag_whose_metadata_qos_differs_from_the_storage_reads_every_message(
    tmp_path: Path,
) -> None:
    bag = _copy("talker_mcap", tmp_path)
    with open_episode(bag) as ep:
        assert ep.topics["/topic"].count == 10
        t = int(ep.topics["/topic"].times_ns[9])
        assert ep.reader.fetch("/topic", [t])[t].data == "Hello, world! 9"


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_jazzy_service_event_topics_do_not_sink_the_bag(
    tmp_path: Path, storage: str, capsys: pytest.CaptureFixture[str]
) -> None:
    bag = _copy(f"jazzy_service_events_{storage}", tmp_path)
    with open_episode(bag) as ep:
        assert ep.topics["/test_service1/_service_event"].count == 4
        t = int(ep.topics["/test_topic1"].times_ns[0])
        assert ep.reader.fetch("/test_topic1", [t])[t].string_value_default1 == "Hello world!"
        with pytest.raises(EpisodeError) as bad:  # its schema: only this topic is unreadable
            ep.reader.fetch(
                "/test_service1/_service_event",
                [0, *ep.topics["/test_service1/_service_event"].times_ns[:1].tolist()],
            )
        assert "/test_service1/_service_event" in str(bad.value)
    # No camera: labeling says so in one line naming what was found, never "corrupt".
    assert label_main([str(bag), "--task", TASK, "-q"]) == 1
    err = capsys.readouterr().err
    assert f"{bag}: no image topic; found " in err and "/test_topic1" in err
    assert "corrupt" not in err


def test_split_recording_without_metadata_is_named_with_the_fix(tmp_path: Path) -> None:
    folder = _copy("split_mcap_no_metadata", tmp_path)
    found = discover_items([tmp_path])
    assert len(found.episodes) == 3
    (line,) = found.problems
    assert str(folder) in line and "split in 3 files" in line
    assert "ros2 bag reindex -s mcap" in line


def _sqlite3_bag(path: Path) -> Path:
    store = get_typestore(Stores.ROS2_HUMBLE)
    with Writer2(path, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        c = [
            w.add_connection(cam, "sensor_msgs/msg/CompressedImage", typestore=store)
            for cam in F.CAMS
        ]
        for t in F.camera_times():
            for ci, conn in enumerate(c):
                msg = F._compressed(t, F.jpeg(t, ci))
                w.write(conn, t, bytes(store.serialize_cdr(msg, "sensor_msgs/msg/CompressedImage")))
    return path


def test_sqlite3_files_without_metadata_yaml_are_one_line_with_the_fix(tmp_path: Path) -> None:
    bag = _sqlite3_bag(tmp_path / "rec")
    with open_episode(bag) as ep:  # with its metadata.yaml: both cameras, real frames
        t = 2 * NS
        assert ep.frames(F.CAMS[1], [t])[t].data == F.jpeg(t, 1)
    (bag / "metadata.yaml").unlink()
    found = discover_items([tmp_path])
    assert found.episodes == ()
    (line,) = found.problems
    assert str(bag) in line and "without metadata.yaml" in line
    assert "ros2 bag reindex -s sqlite3" in line


def test_git_lfs_pointers_say_run_git_lfs_pull(tmp_path: Path) -> None:
    pointer = (
        "version https://git-lfs.github.com/spec/v1\n"
        "oid sha256:4d7a214614ab2935c943f9e0ff69d22eadbb8f32b1258daaa5e2ca24d17e2393\n"
        "size 12345\n"
    )
    for name in ("ep.mcap", "ep.bag", "ep.hdf5"):
        (tmp_path / name).write_text(pointer)
        with pytest.raises(EpisodeError) as err:
            open_episode(tmp_path / name)
        assert str(tmp_path / name) in str(err.value) and "git lfs pull" in str(err.value)


def _ros1_bag(path: Path, compression: str) -> Path:
    store = get_typestore(Stores.ROS1_NOETIC)
    spec = EpisodeSpec(duration_s=10.0, camera_hz=30.0, state_hz=100.0, size=64)
    w = Writer1(path)
    if compression != "none":
        w.set_compression(getattr(Writer1.CompressionFormat, compression.upper()))
    with w:
        conns: dict[str, object] = {}
        for topic, msgtype, t, msg in episode_messages(spec, store, ros1=True):
            if topic not in conns:
                conns[topic] = w.add_connection(topic, msgtype, typestore=store)
            w.write(conns[topic], t, store.serialize_ros1(msg, msgtype))  # type: ignore[arg-type]
    return path


@pytest.mark.parametrize("compression", ["none", "bz2", "lz4"])
def test_ros1_index_comes_from_the_bag_index_without_reading_chunks(
    tmp_path: Path, compression: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    bag = _ros1_bag(tmp_path / "ep.bag", compression)
    reads: list[int] = []
    orig = Reader1.messages

    def spy(self: Reader1, *a: object, **k: object):  # type: ignore[no-untyped-def]
        for item in orig(self, *a, **k):  # type: ignore[arg-type]
            reads.append(1)
            yield item

    monkeypatch.setattr(Reader1, "messages", spy)
    with open_episode(bag) as ep:
        assert reads == []  # no message (so no chunk) read to index
        cam = "/cam_wrist/image/compressed"
        assert ep.topics[cam].count == 300 and ep.topics["/joint_states"].count == 1001
        t = ep.frame_time_at(cam, 4 * NS)
        assert t is not None and ep.frames(cam, [t])[t].codec == "jpeg"


def test_ros1_bag_cut_inside_its_last_chunk_is_one_line_naming_it(tmp_path: Path) -> None:
    bag = _ros1_bag(tmp_path / "ep.bag", "none")
    with Reader1(bag) as r:
        last = max(r.chunks.values(), key=lambda c: c.datapos)
    data = bytearray(bag.read_bytes())
    cut = bytes(data[: last.datapos + last.datasize // 2])
    (tmp_path / "cut.bag").write_bytes(cut)
    with pytest.raises(EpisodeError) as err:
        open_episode(tmp_path / "cut.bag")
    assert str(tmp_path / "cut.bag") in str(err.value) and "\n" not in str(err.value)


def test_bag_folder_reader_is_used_for_uncompressed_storage(tmp_path: Path) -> None:
    bag = _sqlite3_bag(tmp_path / "rec")
    with open_episode(bag) as ep:
        assert isinstance(ep.reader, Bag2FolderReader)
