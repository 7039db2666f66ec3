"""Reading every container format: index, frames at a time, steps, ground truth, bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data_schemas.errors import EpisodeError
from data_schemas.readers import discover, open_episode
from data_schemas.readers.mcap_file import McapFileReader
from tests.episode_factory import NS, frame_pixels

WRIST = "/cam_wrist/image/compressed"


def test_index_lists_topics_types_and_times(make_episode, fmt) -> None:
    path = make_episode("ep", fmt)
    with open_episode(path) as ep:
        assert ep.index.format == {"mcap": "mcap", "bag1": "rosbag1"}.get(fmt, "rosbag2")
        assert set(ep.topics) == {
            WRIST,
            "/cam_top/image/compressed",
            "/joint_states",
            "/action",
            "/bpp/ground_truth",
        }
        assert ep.topics[WRIST].msgtype == "sensor_msgs/msg/CompressedImage"
        assert ep.topics["/joint_states"].msgtype == "sensor_msgs/msg/JointState"
        assert ep.topics[WRIST].count == 60
        assert ep.topics["/joint_states"].count == 301
        assert ep.start_ns == 0 and ep.end_ns == 6 * NS
        assert np.all(np.diff(ep.topics[WRIST].times_ns) > 0)


@pytest.mark.parametrize("image_format", ["jpeg", "png", "rgb8", "bgr8", "rgba8", "bgra8", "mono8"])
def test_frames_decode_to_the_recorded_pixels(make_episode, fmt, image_format) -> None:
    path = make_episode("ep", fmt, image_format=image_format)
    with open_episode(path) as ep:
        t = ep.frame_time_at(WRIST, int(2.05 * NS))
        assert t == 2 * NS  # newest frame at or before the time, 10 Hz camera
        frame = ep.frames(WRIST, [t])[t]
        img = frame.rgb()
    expected = frame_pixels(t, 0, 32).astype(int)
    assert img.shape == (32, 32, 3) and img.dtype == np.uint8
    if image_format == "mono8":
        gray = expected @ np.array([0.299, 0.587, 0.114])
        assert np.abs(img[..., 0] - gray).max() <= 1.5
    elif image_format == "jpeg":
        assert np.abs(img.astype(int) - expected).mean() < 12
    else:
        assert np.array_equal(img, expected)


def test_recorded_jpeg_bytes_pass_through_untouched(make_episode) -> None:
    path = make_episode("ep", "mcap")
    with open_episode(path) as ep:
        frame = ep.frames(WRIST, [NS])[NS]
    assert frame.codec == "jpeg"
    assert frame.jpeg() is frame.data
    smaller = frame.jpeg(max_side=16)
    assert smaller != frame.data and smaller[:2] == b"\xff\xd8"


def test_frame_before_first_is_none_and_step_timeline_is_actions(make_episode) -> None:
    path = make_episode("ep", "mcap", camera_offset_s=0.5)
    with open_episode(path) as ep:
        assert ep.frame_time_at(WRIST, int(0.4 * NS)) is None
        assert ep.step_topic() == "/action"
        assert ep.step_at(int(1.01 * NS)) == 50  # 50 Hz actions, newest at or before
        assert ep.step_at(-5) == 0


def test_step_timeline_is_a_vector_action_topic_as_training_picks_it(tmp_path) -> None:
    """A camera whose name holds "action" is not a timeline; /action wins over another."""
    from tests.episode_factory import EpisodeSpec, write_episode

    cam_spec = EpisodeSpec(duration_s=1.0, cameras=("/action_cam/image/compressed",))
    spec = EpisodeSpec(duration_s=1.0, cameras=cam_spec.cameras, action_topics=())
    with open_episode(write_episode(tmp_path / "a.mcap", "mcap", spec)) as ep:
        assert ep.step_topic() == "/joint_states"
    both = EpisodeSpec(duration_s=1.0, action_topics=("/action", "/a/action"))
    with open_episode(write_episode(tmp_path / "b.mcap", "mcap", both)) as ep:
        assert ep.step_topic() == "/action"


def test_ground_truth_records_in_time_order(make_episode, fmt) -> None:
    path = make_episode("ep", fmt, events=((1.0, 2.0),))
    with open_episode(path) as ep:
        gt = ep.ground_truth()
    assert len(gt) == 301
    on = [t for t, r in gt if r["signals"]["drawer_open"]]
    assert on[0] == 1 * NS and on[-1] == int(1.98 * NS)


def test_mcap_index_reads_no_chunk_payloads(make_episode, monkeypatch) -> None:
    path = make_episode("ep", "mcap", duration_s=20.0)
    calls = []
    orig = McapFileReader._chunk_data

    def spy(self, i):  # type: ignore[no-untyped-def]
        calls.append(i)
        return orig(self, i)

    monkeypatch.setattr(McapFileReader, "_chunk_data", spy)
    with open_episode(path) as ep:
        assert ep.topics[WRIST].count == 200
        assert calls == []
        ep.frames(WRIST, [5 * NS])
        assert len(calls) == 1


def test_no_image_topic_names_what_was_found(make_episode) -> None:
    path = make_episode("ep", "mcap", cameras=())
    with open_episode(path) as ep, pytest.raises(EpisodeError) as e:
        ep.select_cameras(("wrist",))
    msg = str(e.value)
    assert "no image topic" in msg and "/joint_states" in msg and "--camera" in msg


def test_camera_selection_by_selector_and_override(make_episode) -> None:
    path = make_episode("ep", "mcap", cameras=("/left_wrist/image", "/right_wrist/image", "/top"))
    with open_episode(path) as ep:
        assert ep.select_cameras(("wrist",)) == ["/left_wrist/image", "/right_wrist/image"]
        assert ep.select_cameras(("wrist",), ["/top"]) == ["/top"]
        with pytest.raises(EpisodeError, match="camera /nope not found"):
            ep.select_cameras(("wrist",), ["/nope"])


@pytest.mark.parametrize("content", [b"", b"hello, not an mcap\n", b"\x89MCAP0\r\n" + b"\0" * 40])
def test_bad_mcap_gives_one_line_error(tmp_path: Path, content: bytes) -> None:
    p = tmp_path / "bad.mcap"
    p.write_bytes(content)
    with pytest.raises(EpisodeError) as e:
        open_episode(p)
    assert str(tmp_path / "bad.mcap") in str(e.value) and "\n" not in str(e.value)


def test_truncated_files_of_every_format_are_refused(make_episode, fmt, tmp_path: Path) -> None:
    path = make_episode("ep", fmt, folder=tmp_path / "src")
    files = (
        [path] if path.is_file() else sorted(p for p in path.iterdir() if p.name != "metadata.yaml")
    )
    target = files[0]
    data = target.read_bytes()
    target.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(EpisodeError) as e, open_episode(path) as ep:
        for cam in ep.image_topics():
            ep.frames(cam, [int(t) for t in ep.topics[cam].times_ns])
    assert "\n" not in str(e.value)


def test_broken_metadata_yaml_is_refused(tmp_path: Path) -> None:
    bag = tmp_path / "bag"
    bag.mkdir()
    (bag / "metadata.yaml").write_text(":: not [yaml")
    with pytest.raises(EpisodeError, match="bag"):
        open_episode(bag)


def test_discovery_finds_every_format_and_skips_bag_internals(make_episode, tmp_path) -> None:
    root = tmp_path / "eps"
    a = make_episode("a", "mcap", folder=root)
    b = make_episode("b", "bag1", folder=root / "sub")
    c = make_episode("c", "bag2_mcap", folder=root / "sub")
    (root / "notes.txt").write_text("x")
    assert discover([root]) == [a, b, c]
    assert discover([a, a]) == [a]
    with pytest.raises(EpisodeError, match="no such file"):
        discover([tmp_path / "missing"])


def test_raw_image_with_wrong_size_is_an_episode_error(make_episode) -> None:
    path = make_episode("ep", "mcap", image_format="rgb8")
    with open_episode(path) as ep:
        frame = ep.frames(WRIST, [0])[0]
    import dataclasses

    broken = dataclasses.replace(frame, height=64)
    with pytest.raises(EpisodeError, match="expected"):
        broken.rgb()
