"""Recorded episodes: independent decoding, equality with the env, and the project reader."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.reader import read_ros2_messages
from rosbags.typesys import Stores, get_typestore

import sim
from data_schemas.images import encode_jpeg
from data_schemas.readers import open_episode
from sim.record import episode_path, record_episode

TASK, SEED, SIZE = "variable_password", 2, 48
TOPICS = {
    "/cam_top/image/compressed",
    "/cam_wrist/image/compressed",
    "/joint_states",
    "/action",
    "/bpp/ground_truth",
}


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("sim_eps")
    res = record_episode(TASK, SEED, out, image_size=SIZE)
    assert res.success and res.path == episode_path(out, TASK, SEED)
    return res.path


def test_recorded_file_decodes_with_mcap_ros2_support(recorded: Path) -> None:
    by_topic: dict[str, list] = defaultdict(list)
    for m in read_ros2_messages(str(recorded)):
        by_topic[m.channel.topic].append(m)
    assert set(by_topic) == TOPICS
    img = by_topic["/cam_wrist/image/compressed"][0]
    assert img.schema.name == "sensor_msgs/msg/CompressedImage"
    assert img.ros_msg.format == "jpeg"
    rgb = cv2.imdecode(np.frombuffer(bytes(img.ros_msg.data), np.uint8), cv2.IMREAD_COLOR)
    assert rgb.shape == (SIZE, SIZE, 3)
    js = by_topic["/joint_states"]
    assert list(js[0].ros_msg.name) == [
        "gantry_x",
        "gantry_y",
        "gantry_z",
        "finger_left",
        "finger_right",
    ]
    assert len(js) == len(by_topic["/bpp/ground_truth"]) == len(by_topic["/action"]) + 1
    # 50 Hz state, 15 Hz cameras, on a clock starting at 0 ns.
    t = np.array([m.log_time_ns for m in js])
    assert t[0] == 0 and set(np.diff(t)) == {20_000_000}
    cam_t = np.array([m.log_time_ns for m in by_topic["/cam_top/image/compressed"]])
    assert abs(len(cam_t) - (t[-1] / 1e9) * 15) <= 2
    gt = json.loads(by_topic["/bpp/ground_truth"][0].ros_msg.data)
    assert set(gt) == {"signals", "oracle"} and "button_pressed" in gt["signals"]


def test_recorded_file_decodes_with_plain_mcap_and_rosbags(recorded: Path) -> None:
    store = get_typestore(Stores.ROS2_HUMBLE)
    with open(recorded, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        n = 0
        for schema, _channel, message in reader.iter_messages(topics=["/action"]):
            msg = store.deserialize_cdr(message.data, schema.name)
            assert list(msg.name) == ["gantry_x", "gantry_y", "gantry_z", "gripper"]
            assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == message.log_time
            n += 1
    assert n > 100
    ep = meta["bpp.episode"]
    assert ep["task"] == TASK and ep["seed"] == str(SEED) and ep["success"] == "true"
    assert ep["style"] == "steady"  # record_episode's default: the original script
    assert float(ep["score"]) == 1.0 and ep["sim"] == "true" and ep["image_size"] == str(SIZE)
    vec = json.loads(ep["task_vector"])
    assert len(vec) == 12 and sum(vec) == 4.0


def test_env_observations_equal_the_recorded_ones_for_the_same_seed_and_actions(
    recorded: Path,
) -> None:
    with open_episode(recorded) as ep:
        actions = [np.asarray(m.position) for _, m in ep.reader.iter_topic("/action")]
        joints = [
            (t, np.asarray(m.position, np.float32))
            for t, m in ep.reader.iter_topic("/joint_states")
        ]
        cam = "/cam_wrist/image/compressed"
        frame_times = ep.topics[cam].times_ns
        frames = ep.frames(cam, list(frame_times[::7]))
    env = sim.make_env(TASK, seed=SEED, image_size=SIZE)
    obs = env.reset()
    seen = {}
    for k, a in enumerate(actions):
        assert obs.t_ns == joints[k][0]
        assert np.array_equal(obs.proprio, joints[k][1])  # exact, not approximately
        if obs.t_ns in frames:
            seen[obs.t_ns] = obs.images[cam]
        obs = env.step(a)
    assert env.done and env.success
    assert len(seen) == len(frames)
    for t, img in seen.items():
        # Within JPEG tolerance: the recorded frame equals the env frame JPEG-round-tripped.
        roundtrip = cv2.cvtColor(
            cv2.imdecode(np.frombuffer(encode_jpeg(img, 90), np.uint8), cv2.IMREAD_COLOR),
            cv2.COLOR_BGR2RGB,
        )
        recorded_rgb = frames[t].rgb().astype(int)
        assert np.abs(recorded_rgb - roundtrip.astype(int)).max() <= 1, f"frame at {t}"
        assert np.abs(recorded_rgb - img.astype(int)).mean() < 10.0
    first, last = min(seen), max(seen)
    assert np.abs(seen[first].astype(int) - seen[last].astype(int)).mean() > 1.0


def test_recorded_episode_opens_with_the_project_reader(recorded: Path) -> None:
    with open_episode(recorded) as ep:
        assert set(ep.topics) >= TOPICS
        assert ep.start_ns == 0
        assert ep.step_topic() == "/action"
        assert sorted(ep.image_topics()) == sorted(t for t in TOPICS if "image" in t)
        assert ep.select_cameras(("wrist",)) == ["/cam_wrist/image/compressed"]
        gt = ep.ground_truth()
        presses = [r["signals"]["button_pressed"] for _, r in gt]
        assert sum(1 for a, b in zip([False, *presses], presses, strict=False) if b and not a) == 4
        assert gt[-1][1]["oracle"] == [0.0, 0.0, 0.0, 1.0]
        assert ep.metadata("bpp.episode")["success"] == "true"


def test_a_failed_demo_writes_no_file(tmp_path: Path) -> None:
    env = sim.make_env(TASK, seed=0, image_size=16)
    env.horizon_s = 1.0  # too short to finish
    res = record_episode(TASK, 0, tmp_path, env=env)
    assert not res.success and res.path is None
    assert list(tmp_path.iterdir()) == []


def test_stub_labels_on_a_recorded_episode_equal_the_signal_onsets(
    recorded: Path, tmp_path: Path
) -> None:
    from labeler.cli import main as bpp_label
    from tests.sim.helpers import sampled_onsets

    out = tmp_path / "labels"
    assert bpp_label([str(recorded), "--task", TASK, "--out", str(out), "--vlm", "stub"]) == 0
    sidecar = json.loads(next(out.rglob("*.keyframes.json")).read_text())
    with open_episode(recorded) as ep:
        gt = ep.ground_truth()
        start = max(int(ep.topics[t].times_ns[0]) for t in ep.image_topics())
    edges = sampled_onsets(
        [t for t, _ in gt], [r["signals"]["button_pressed"] for _, r in gt], start, 2.0
    )
    assert [k["t_ns"] for k in sidecar["keyframes"]] == edges
    assert len(edges) == 4
