"""LeRobot datasets (v2.0, v2.1, v3.0 layouts) read as episodes: discovery, frames by time
from MP4, decode economy, hashing, errors, and the label -> train flow."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from data_schemas import sidecar as sc
from data_schemas.episode import vector_from_msg
from data_schemas.errors import EpisodeError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import discover, format_of, open_episode
from data_schemas.readers.lerobot_video import VideoFile
from tests.formats_factory import (
    LeRobotSpec,
    frame_level,
    level_of,
    state_at,
    write_lerobot,
)

NS = 1_000_000_000
VERSIONS = ["v2.0", "v2.1", "v3.0"]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    base = tmp_path_factory.mktemp("lerobot")
    return {v: write_lerobot(base / f"ds_{v}", LeRobotSpec(version=v)) for v in VERSIONS}


@pytest.mark.parametrize("version", VERSIONS)
def test_each_episode_is_an_episode(datasets: dict[str, Path], version: str) -> None:
    root = datasets[version]
    eps = discover([root.parent])
    mine = [e for e in eps if e.parent == root]
    assert mine == [root / "episode_000000", root / "episode_000001"]
    assert format_of(mine[1]) == "lerobot" and not mine[1].exists()
    assert discover([mine[1]]) == [mine[1]]  # a virtual path names itself
    for e, path in enumerate(mine):
        with open_episode(path) as ep:
            assert ep.image_topics() == ["/cam_high", "/cam_left_wrist"]
            assert ep.select_cameras(["wrist"]) == ["/cam_left_wrist"]
            assert ep.step_topic() == "/action"
            times = ep.step_times()
            assert len(times) == 30 and times[:3].tolist() == [0, NS // 10, 2 * NS // 10]
            assert (ep.start_ns, ep.end_ns) == (0, 29 * NS // 10)
            rows = [0, 4, 11, 29]
            for c, cam in enumerate(ep.image_topics()):
                frames = ep.frames(cam, [int(times[i]) for i in rows])
                for i in rows:
                    img = frames[int(times[i])].rgb()
                    assert img.shape == (48, 64, 3)
                    assert abs(level_of(img) - frame_level(e, i, c)) < 3.0, (path, cam, i)
            msg = ep.reader.fetch("/joint_states", [int(times[7])])[int(times[7])]
            np.testing.assert_allclose(vector_from_msg(msg), state_at(e, 7, 6), rtol=1e-5)
            act = dict(ep.reader.iter_topic("/action"))
            assert len(act) == 30
            md = ep.metadata("lerobot.episode")
            assert md["codebase_version"] == version and json.loads(md["tasks"]) == [
                "open the drawer"
            ]


def test_only_the_frames_a_query_needs_are_decoded(tmp_path: Path) -> None:
    # One keyframe every 10 frames: 1 Hz queries at fps 10 land on keyframes.
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(version="v3.0", duration_s=5.0, gop=10))
    path = root / "episode_000001"
    with open_episode(path) as ep:
        times = ep.step_times()
        want = [int(times[i]) for i in (0, 10, 20, 30, 40)]
        ep.frames("/cam_high", want)
        video = ep.reader.video("observation.images.cam_high")  # type: ignore[attr-defined]
        assert video.frames_decoded <= len(want) * 2 and video.seeks == len(want)
        # Only episode 1's span of the shared file is indexed: keyframes at 5..9 s.
        np.testing.assert_allclose(video.keyframes(), [5.0, 6.0, 7.0, 8.0, 9.0])
    # One GOP per episode: one forward pass serves every time in order.
    root = write_lerobot(tmp_path / "ds2", LeRobotSpec(version="v2.1", duration_s=5.0, gop=50))
    with open_episode(root / "episode_000000") as ep:
        times = ep.step_times()
        got = ep.frames("/cam_high", [int(times[i]) for i in (40, 5, 22)])
        video = ep.reader.video("observation.images.cam_high")  # type: ignore[attr-defined]
        assert video.seeks == 1 and video.frames_decoded == 41
        assert abs(level_of(got[int(times[22])].rgb()) - frame_level(0, 22, 0)) < 3.0


def test_random_time_sets_give_the_right_frames(tmp_path: Path) -> None:
    # Keyframes every 7 frames: times land before, on and after keyframes, in any order,
    # across calls that reuse (or must abandon) the decoder's forward pass.
    spec = LeRobotSpec(version="v3.0", episodes=2, cams=("cam_high",), duration_s=4.0, gop=7)
    root = write_lerobot(tmp_path / "ds", spec)
    rng = np.random.default_rng(3)
    with open_episode(root / "episode_000001") as ep:
        times = ep.step_times()
        for _ in range(12):
            rows = rng.choice(40, size=int(rng.integers(1, 6)), replace=False)
            got = ep.frames("/cam_high", [int(times[i]) for i in rows])
            for i in rows:
                assert abs(level_of(got[int(times[i])].rgb()) - frame_level(1, int(i), 0)) < 1.4


def test_video_times_past_the_end_are_left_out(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(version="v2.1", episodes=1))
    v = VideoFile(root / "videos/chunk-000/observation.images.cam_high/episode_000000.mp4")
    got = v.frames_at([0.0, 2.9, 7.0], 0.05)
    assert sorted(got) == [0.0, 2.9]
    v.close()


def test_hash_covers_rows_and_video_of_the_episode_only(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(version="v3.0"))
    e0, e1 = root / "episode_000000", root / "episode_000001"
    h0, h1 = episode_sha256(e0), episode_sha256(e1)
    assert h0 != h1 and episode_sha256(e0) == h0
    data = root / "data/chunk-000/file-000.parquet"
    t = pq.read_table(data)
    act = t.column("action").to_pylist()
    act[-1] = [9.0] * 6  # the last row belongs to episode 1
    pq.write_table(
        t.set_column(
            t.column_names.index("action"), "action", pa.array(act, t.schema.field("action").type)
        ),
        data,
    )
    assert episode_sha256(e0) == h0 and episode_sha256(e1) != h1


def test_clear_errors(tmp_path: Path) -> None:
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(version="v2.1", episodes=1))
    with pytest.raises(EpisodeError, match="no episode 5"):
        open_episode(root / "episode_000005")
    (root / "videos/chunk-000/observation.images.cam_high/episode_000000.mp4").write_bytes(b"x")
    with (
        open_episode(root / "episode_000000") as ep,
        pytest.raises(EpisodeError, match=r"episode_000000\.mp4"),
    ):
        ep.frames("/cam_high", [0])
    info = json.loads((root / "meta/info.json").read_text())
    info["codebase_version"] = "v1.6"
    (root / "meta/info.json").write_text(json.dumps(info))
    with pytest.raises(EpisodeError, match=r"codebase_version 'v1\.6' is not supported"):
        open_episode(root / "episode_000000")


def test_image_features_in_the_rows(tmp_path: Path) -> None:
    spec = LeRobotSpec(version="v2.1", episodes=1, cams=("cam_high",), image_cams=("cam_wrist",))
    root = write_lerobot(tmp_path / "ds", spec)
    with open_episode(root / "episode_000000") as ep:
        assert ep.topics["/cam_wrist"].msgtype == "sensor_msgs/msg/CompressedImage"
        t = int(ep.step_times()[6])
        f = ep.frames("/cam_wrist", [t])[t]
        assert f.codec == "png" and level_of(f.rgb()) == pytest.approx(
            frame_level(0, 6, 1), abs=0.5
        )


def _bright(threshold: float):  # type: ignore[no-untyped-def]
    from tests.support.vlm_servers import ReceivedRequest

    def answer(req: ReceivedRequest) -> str:
        img = cv2.imdecode(np.frombuffer(req.images[-1], np.uint8), cv2.IMREAD_COLOR)
        return "YES" if float(img.mean()) > threshold else "NO"

    return answer


@pytest.mark.slow
def test_label_with_out_then_train_from_those_sidecars(tmp_path: Path) -> None:
    from data_schemas.tasks import get_task
    from labeler.cli import main as label
    from tests.support.vlm_servers import FakeOpenAIServer
    from trainer.core.config import make_config
    from trainer.train.loop import build_dataset

    root = write_lerobot(tmp_path / "ds", LeRobotSpec(version="v3.0", duration_s=5.0))
    out = tmp_path / "sidecars"
    args = ["--task", "drawer_search", "--vlm", "openai", "--model", "fake-vl", "-q"]
    with FakeOpenAIServer(answer=_bright(100.0)) as srv:
        rc = label([str(root), *args, "--base-url", srv.url, "--out", str(out), "--no-cache"])
    assert rc == 0
    assert not list(root.glob("*.keyframes.json"))  # nothing written into the dataset
    for e in range(2):
        path = root / f"episode_{e:06d}"
        s = sc.load(sc.sidecar_path(path, "drawer_search", out, root))
        assert s.complete and s.episode.sha256 == episode_sha256(path)
        assert len(s.queries) == 5 and s.detector.cameras == ("/cam_left_wrist",)
        # The brightness rule on the wrist camera (index 1) gives the expected rising edges.
        yes = [frame_level(e, k * 10, 1) > 100 for k in range(5)]
        edges = [k * NS for k in range(5) if yes[k] and (k == 0 or not yes[k - 1])]
        assert [k.t_ns for k in s.keyframes] == edges
    task = get_task("drawer_search")
    cfg = make_config(
        "small",
        task=task.name,
        method="bpp",
        image_size=32,
        chunk=8,
        latency_s=0.5,
        sidecar_dir=str(out),
    )
    ds, cams = build_dataset([root], cfg, task, tmp_path / "cache")
    got = sorted(int(t) for e in ds.eps for t in e.keyframes_ns)
    want = sorted(
        k.t_ns
        for e in range(2)
        for k in sc.load(sc.sidecar_path(root / f"episode_{e:06d}", task.name, out, root)).keyframes
    )
    assert got == want  # the keyframes came from the --out sidecars
    assert cams == ("/cam_high", "/cam_left_wrist") and len(ds) == 100
    assert ds[99]["actions"].shape == (8, 6)
