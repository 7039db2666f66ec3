"""ALOHA HDF5 episodes read like bags: cameras, joint states, actions, times, errors, training."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from data_schemas.episode import vector_from_msg
from data_schemas.errors import EpisodeError
from data_schemas.hashing import episode_sha256
from data_schemas.readers import discover, format_of, open_episode
from tests.formats_factory import (
    ALOHA_CAMS,
    AlohaSpec,
    action_at,
    frame_level,
    level_of,
    qpos_at,
    write_aloha,
)

MS = 1_000_000
NS = 1_000_000_000


@pytest.mark.parametrize("compress", [False, True])
def test_aloha_episode_looks_like_a_bag(tmp_path: Path, compress: bool) -> None:
    p = write_aloha(
        tmp_path / "episode_0.hdf5", AlohaSpec(steps=60, cams=ALOHA_CAMS, compress=compress)
    )
    assert format_of(p) == "aloha_hdf5"
    with open_episode(p) as ep:
        assert ep.image_topics() == sorted(f"/{c}" for c in ALOHA_CAMS)
        kind = "sensor_msgs/msg/CompressedImage" if compress else "sensor_msgs/msg/Image"
        assert {ep.topics[f"/{c}"].msgtype for c in ALOHA_CAMS} == {kind}
        assert ep.select_cameras(["wrist"]) == ["/cam_left_wrist", "/cam_right_wrist"]
        assert ep.select_cameras(["high"]) == ["/cam_high"]
        assert ep.step_topic() == "/action"
        times = ep.step_times()
        assert times[:3].tolist() == [0, 20 * MS, 40 * MS]  # 50 Hz by default
        assert (ep.start_ns, ep.end_ns) == (0, 59 * 20 * MS)
        want = [0, 7, 33, 59]
        frames = ep.frames("/cam_left_wrist", [int(times[i]) for i in want])
        for i in want:
            f = frames[int(times[i])]
            assert f.codec == ("jpeg" if compress else "raw")
            assert f.rgb().shape == (48, 64, 3)
            assert abs(level_of(f.rgb()) - frame_level(0, i, 1)) < 2.5
            if compress:  # the recorded JPEG, cut at its end: no padding passed on
                assert f.data.endswith(b"\xff\xd9") and f.jpeg() == f.data
        js = dict(ep.reader.iter_topic("/joint_states"))
        assert len(js) == 60
        msg = js[int(times[10])]
        np.testing.assert_allclose(vector_from_msg(msg), qpos_at(10, 14), rtol=1e-6)
        np.testing.assert_allclose(msg.velocity, np.full(14, 0.5))
        act = ep.reader.fetch("/action", [int(times[5])])[int(times[5])]
        np.testing.assert_allclose(vector_from_msg(act), action_at(5, 14), rtol=1e-6)
        assert ep.metadata("aloha.episode")["compress"] == ("true" if compress else "false")


def test_control_rate_attribute_sets_the_clock(tmp_path: Path) -> None:
    p = write_aloha(tmp_path / "e.hdf5", AlohaSpec(steps=10, rate_hz=25.0))
    with h5py.File(p, "a") as f:  # Mobile ALOHA: base velocity commands
        f.create_dataset("base_action", data=np.arange(20, dtype=np.float64).reshape(10, 2))
    with open_episode(p) as ep:
        assert ep.step_topic() == "/action"
        base = dict(ep.reader.iter_topic("/base_action"))
        assert vector_from_msg(base[40 * MS]).tolist() == [2.0, 3.0]
        assert ep.step_times()[:2].tolist() == [0, 40 * MS]
        assert ep.metadata("aloha.episode")["control_rate_hz"] == "25.0"


def test_jpeg_rows_without_compress_len_are_cut_at_their_end(tmp_path: Path) -> None:
    p = write_aloha(tmp_path / "e.hdf5", AlohaSpec(steps=8, compress=True))
    with h5py.File(p, "a") as f:
        del f["compress_len"]
    with open_episode(p) as ep:
        t = int(ep.step_times()[3])
        f = ep.frames("/cam_high", [t])[t]
        assert f.data.endswith(b"\xff\xd9") and not f.data.endswith(b"\x00")
        assert abs(level_of(f.rgb()) - frame_level(0, 3, 0)) < 2.5


def test_discovery_hashing_and_errors(tmp_path: Path) -> None:
    a = write_aloha(tmp_path / "aloha" / "episode_0.hdf5", AlohaSpec(steps=5))
    b = write_aloha(tmp_path / "aloha" / "sub" / "episode_1.hdf5", AlohaSpec(steps=5, episode=1))
    (tmp_path / "aloha" / "broken.hdf5").write_bytes(b"not hdf5 at all")
    found = discover([tmp_path / "aloha"])
    assert a in found and b in found
    h = episode_sha256(a)
    with h5py.File(a, "a") as f:
        f["action"][0, 0] = 42.0
    assert episode_sha256(a) != h
    with pytest.raises(EpisodeError, match=r"broken\.hdf5: not a readable HDF5 file"):
        open_episode(tmp_path / "aloha" / "broken.hdf5")
    with h5py.File(tmp_path / "no_qpos.hdf5", "w") as f:
        f.create_dataset("action", data=np.zeros((3, 2)))
    with pytest.raises(EpisodeError, match="no /observations/qpos"):
        open_episode(tmp_path / "no_qpos.hdf5")
    with h5py.File(b, "a") as f:  # a camera cut short: a truncated recording
        del f["observations/images/cam_high"]
        f["observations/images"].create_dataset("cam_high", data=np.zeros((2, 48, 64, 3), np.uint8))
    with pytest.raises(EpisodeError, match="cam_high has 2 frames, qpos 5"):
        open_episode(b)


@pytest.mark.slow
def test_label_review_train_on_an_aloha_folder(tmp_path: Path) -> None:
    """The holdout-style flow: bpp-label (an OpenAI-compatible VLM on 127.0.0.1), a person's
    edit saved as the viewer saves it (compare-and-swap), then a bpp training set."""
    import dataclasses

    import cv2

    from data_schemas import sidecar as sc
    from data_schemas.tasks import get_task
    from labeler.cli import main as label
    from tests.support.vlm_servers import FakeOpenAIServer, ReceivedRequest
    from trainer.core.config import make_config
    from trainer.train.loop import build_dataset

    def bright(req: ReceivedRequest) -> str:
        img = cv2.imdecode(np.frombuffer(req.images[-1], np.uint8), cv2.IMREAD_COLOR)
        return "YES" if float(img.mean()) > 90 else "NO"

    task = get_task("drawer_search")
    folder = tmp_path / "aloha"
    eps = [
        write_aloha(folder / f"episode_{e}.hdf5", AlohaSpec(steps=200, episode=e)) for e in (0, 1)
    ]
    args = ["--task", task.name, "--vlm", "openai", "--model", "fake-vl", "--no-cache", "-q"]
    with FakeOpenAIServer(answer=bright) as srv:
        assert label([str(folder), *args, "--base-url", srv.url]) == 0
        assert srv.request_count == 8  # 2 episodes x 4 s at 1 Hz
    s0, s1 = (sc.load(sc.sidecar_path(p, task.name)) for p in eps)
    # Wrist levels at 0..3 s: episode 0 43, 73, 103, 133; episode 1 93, 123, 153, 183.
    assert [k.t_ns for k in s0.keyframes] == [2 * NS]
    assert [k.t_ns for k in s1.keyframes] == [0]
    assert s0.detector.cameras == ("/cam_left_wrist",)
    edited = dataclasses.replace(
        s0,
        keyframes=(sc.Keyframe(3 * NS, 150, "human"),),
        review=dataclasses.replace(s0.review, status="edited"),
    )
    sc.save(sc.sidecar_path(eps[0], task.name), edited, s0.review.revision)
    cfg = make_config("small", task=task.name, method="bpp", image_size=32, chunk=8, latency_s=0.5)
    ds, cams = build_dataset([folder], cfg, task, tmp_path / "cache")
    assert list(cams) == ["/cam_high", "/cam_left_wrist"]
    assert [e.keyframes_ns.tolist() for e in ds.eps] == [[3 * NS], [0]]
    r = ds[len(ds) - 1]
    assert r["actions"].shape == (8, 14) and r["kf"].shape[0] == ds.stats.max_keyframes
