"""Robot view: URDF parsing, forward kinematics, poses from the episode's joint states."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import msgspec
import numpy as np
import pytest
import viser
import websockets.asyncio.client as ws_client

from data_schemas.messages import COMPRESSED_IMAGE, JOINT_STATE, compressed_image, joint_state
from data_schemas.readers import open_episode
from data_schemas.tasks import get_task
from data_schemas.writer import McapEpisodeWriter
from tests.support.review_episodes import CAMERA_MESSAGE, SEC, TASK, frame_jpeg
from viewer.app import ReviewApp
from viewer.catalog import Catalog
from viewer.robot import JointTrack, UrdfError, forward_kinematics, parse_urdf
from viewer.security import start_server

ARM = """<?xml version="1.0"?>
<robot name="arm">
  <link name="base"><visual><geometry><box size="0.2 0.2 0.1"/></geometry></visual></link>
  <link name="upper">
    <visual><origin xyz="0.25 0 0"/><geometry><cylinder radius="0.03" length="0.5"/></geometry>
      <material name="red"><color rgba="1 0 0 1"/></material></visual>
  </link>
  <link name="tool"><visual><geometry><sphere radius="0.04"/></geometry></visual></link>
  <link name="cam"><visual><geometry><mesh filename="package://arm/cam.stl"/></geometry></visual>
  </link>
  <joint name="shoulder" type="revolute">
    <parent link="base"/><child link="upper"/><origin xyz="0 0 0.1"/><axis xyz="0 0 1"/>
  </joint>
  <joint name="slide" type="prismatic">
    <parent link="upper"/><child link="tool"/><origin xyz="0.5 0 0"/><axis xyz="1 0 0"/>
  </joint>
  <joint name="mount" type="fixed">
    <parent link="tool"/><child link="cam"/><origin xyz="0 0 0.05" rpy="0 0 1.5707963"/>
  </joint>
</robot>
"""


@pytest.fixture
def urdf(tmp_path: Path) -> Path:
    p = tmp_path / "arm.urdf"
    p.write_text(ARM)
    return p


def test_forward_kinematics_follows_revolute_prismatic_and_fixed_joints(urdf: Path):
    robot = parse_urdf(urdf)
    assert robot.root == "base"
    assert [j.name for j in robot.joints] == ["shoulder", "slide", "mount"]
    assert robot.links["upper"][0].rgb == (255, 0, 0)
    poses = forward_kinematics(robot, {"shoulder": np.pi / 2, "slide": 0.1})
    np.testing.assert_allclose(poses["upper"][:3, 3], [0, 0, 0.1], atol=1e-9)
    np.testing.assert_allclose(poses["tool"][:3, 3], [0, 0.6, 0.1], atol=1e-9)
    np.testing.assert_allclose(poses["cam"][:3, 3], [0, 0.6, 0.15], atol=1e-9)
    # tool x axis points along world +y after the 90 degree shoulder turn
    np.testing.assert_allclose(poses["tool"][:3, 0], [0, 1, 0], atol=1e-9)


def test_bad_urdf_is_a_one_line_error(tmp_path: Path):
    bad = tmp_path / "bad.urdf"
    bad.write_text("<robot><link name='a'/><link name='b'/></robot>")
    with pytest.raises(UrdfError, match="one root link"):
        parse_urdf(bad)
    bad.write_text(
        "<robot><link name='a'><visual><geometry><box size='1 x 1'/></geometry>"
        "</visual></link></robot>"
    )
    with pytest.raises(UrdfError, match="expected 3 numbers"):
        parse_urdf(bad)


def _episode_with_joints(path: Path) -> Path:
    with McapEpisodeWriter(path) as w:
        for i in range(11):
            t = SEC + i * SEC // 10
            w.write(
                "/cam/image/compressed", COMPRESSED_IMAGE, t, compressed_image(t, frame_jpeg(0, i))
            )
        for i in range(51):
            t = SEC + i * SEC // 50
            w.write(
                "/joint_states",
                JOINT_STATE,
                t,
                joint_state(t, ["shoulder", "slide"], [i * np.pi / 100, 0.0]),
            )
            w.write("/action", JOINT_STATE, t, joint_state(t, ["shoulder", "slide"], [9.0, 9.0]))
    return path


def test_joint_track_reads_measured_states_not_actions(tmp_path: Path):
    ep = _episode_with_joints(tmp_path / "ep.mcap")
    with open_episode(ep) as e:
        track = JointTrack.from_episode(e)
    assert track is not None and track.topic == "/joint_states"
    assert track.names == ("shoulder", "slide")
    assert track.at(SEC + SEC // 2 + 5)["shoulder"] == pytest.approx(25 * np.pi / 100)
    assert track.at(0)["shoulder"] == 0.0


def test_app_poses_the_robot_at_the_slider_time(tmp_path: Path, urdf: Path):
    root = tmp_path / "eps"
    _episode_with_joints(root / "ep.mcap")
    server, _ = start_server("127.0.0.1", 0)
    app = ReviewApp(server, Catalog([root], TASK), get_task(TASK), robot=parse_urdf(urdf))
    port = server.get_port()
    try:

        async def run() -> tuple[float, float]:
            async with ws_client.connect(
                f"ws://127.0.0.1:{port}",
                origin=f"http://127.0.0.1:{port}",  # type: ignore[arg-type]
                subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
                max_size=None,
            ) as c:
                await c.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
                end = time.monotonic() + 20
                while (
                    not (app.views and next(iter(app.views.values())).track)
                    and time.monotonic() < end
                ):
                    await asyncio.sleep(0.05)
                view = next(iter(app.views.values()))
                assert view.robot_view is not None
                tool = view.robot_view.frames["tool"]
                at_start = float(tool.position[1])
                await asyncio.to_thread(view.request_seek, 1.0)  # shoulder at pi/2
                return at_start, float(tool.position[1])

        at_start, at_end = asyncio.run(run())
        assert at_start == pytest.approx(0.0, abs=1e-9)
        assert at_end == pytest.approx(0.5, abs=1e-6)
    finally:
        app.stop()
        server.stop()
