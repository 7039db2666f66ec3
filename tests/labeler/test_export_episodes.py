"""`bpp-label export --to lerobot` from MCAP, ROS 1/2 bags and ALOHA HDF5: a new LeRobot
v3.0 dataset read back with our reader, pyarrow and PyAV (LeRobot's own `LeRobotDataset`
where the `lerobot` package is installed), and trained on by `bpp-train` to the arrays the
source gives."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from data_schemas import messages as m
from data_schemas.images import encode_jpeg
from data_schemas.readers import open_episode
from data_schemas.readers.lerobot_keyframes import exported_keyframes
from data_schemas.tasks import get_task
from data_schemas.writer import McapEpisodeWriter
from labeler.cli import main as label_main
from labeler.export_episodes import camera_key
from tests.episode_factory import FORMATS, EpisodeSpec, Format, episode_path
from tests.episode_factory import write_episode as write_any
from tests.formats_factory import (
    AlohaSpec,
    LeRobotSpec,
    write_aloha,
    write_keyframes,
    write_lerobot,
)
from tests.trainer.factory import write_episode, write_sidecar
from trainer.core.config import make_config
from trainer.train.loop import build_dataset

NS = 1_000_000_000
TASK = "fixed_password"


def _export(src: Path, dest: Path, *flags: str, task: str = TASK) -> int:
    return label_main(
        ["export", str(src), "--task", task, "--to", "lerobot", "--dest", str(dest), *flags]
    )


def _sim_like(d: Path, n: int = 2) -> Path:
    """`n` labeled sim-like MCAP episodes with cameras, joint states and actions at 10 Hz."""
    d.mkdir(parents=True)
    for i, kfs in zip(range(n), ((0.6, 1.6), (1.05,)), strict=False):
        ep = write_episode(
            d / f"demo-{'ab'[i]}.mcap", seed=i, cam_hz=10, ctrl_hz=10, px=32, keyframes_s=kfs
        )
        write_sidecar(ep, TASK, kfs)
    return d


def test_camera_keys_drop_transport_parts() -> None:
    assert camera_key("/cam_top/image/compressed") == "observation.images.cam_top"
    assert camera_key("/cam_high") == "observation.images.cam_high"
    assert camera_key("/camera/color/image_raw") == "observation.images.camera_color"


def test_mcap_to_lerobot_v3_trains_to_the_same_arrays(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _sim_like(tmp_path / "demos")
    dest = tmp_path / "export"
    assert _export(src, dest, "--video-codec", "h264") == 0
    out = capsys.readouterr().out
    assert "2 episodes, 60 frames at 10 fps, 3 keyframes" in out
    copy = dest / "demos"
    info = json.loads((copy / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["fps"] == 10
    assert info["features"]["observation.images.cam_top"]["info"]["video.codec"] == "h264"
    assert info["features"]["action"]["names"] == ["j0", "j1", "j2"]
    assert not list(copy.rglob("*.keyframes.json"))  # the export carries no sidecars
    rows = pq.read_table(copy / "data/chunk-000/file-000.parquet").to_pylist()
    marked = [(r["episode_index"], r["frame_index"]) for r in rows if r["bpp_keyframe_" + TASK]]
    assert marked == [(0, 6), (0, 16), (1, 10)]  # 1.05 s: the row at or before, 10
    stats = json.loads((copy / "meta/stats.json").read_text())
    assert stats["action"]["count"] == [60] and len(stats["action"]["q99"]) == 3
    assert np.asarray(stats["observation.images.cam_top"]["mean"]).shape == (3, 1, 1)
    tasks = pq.read_table(copy / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == [TASK]
    assert exported_keyframes(copy / "episode_000001", TASK).tolist() == [1_050_000_000]

    task = get_task(TASK)
    cfg = make_config("small", task=TASK, method="bpp", image_size=32, chunk=8, latency_s=0.5)
    a, _ = build_dataset([src], cfg, task, tmp_path / "cache_a")
    b, _ = build_dataset([copy], cfg, task, tmp_path / "cache_b")  # keyframes from the column
    assert a.stats == b.stats
    assert len(a) == len(b) == 60
    for k in a.index:
        assert np.array_equal(a.index[k], b.index[k]), k
    for i in range(len(a)):
        ra, rb = a[i], b[i]
        for k in ra:
            assert np.array_equal(ra[k], rb[k]), (i, k)
    for ea, eb in zip(a.eps, b.eps, strict=True):
        assert np.array_equal(ea.actions, eb.actions)
        assert np.array_equal(ea.proprio, eb.proprio)
        assert np.array_equal(ea.action_times - ea.start_ns, eb.action_times - eb.start_ns)
        assert np.array_equal(ea.keyframes_ns - ea.start_ns, eb.keyframes_ns - eb.start_ns)
        assert np.array_equal(ea.task_vector, eb.task_vector)  # from bpp/metadata
        for ca, cb in zip(ea.cameras, eb.cameras, strict=True):
            assert ca.frames.shape == cb.frames.shape
            diff = np.abs(ca.frames.astype(np.int16) - cb.frames.astype(np.int16))
            assert diff.mean() < 6.0  # JPEG -> H.264 -> 32 px: lossy, not different frames


def test_video_frames_sit_where_lerobot_looks_for_them(tmp_path: Path) -> None:
    """LeRobot decodes row i of an episode at from_timestamp + timestamp_i and accepts the
    nearest frame within 1e-4 s; the AV1 video has a frame exactly there for every row."""
    src = _sim_like(tmp_path / "demos")
    assert _export(src, tmp_path / "export") == 0
    copy = tmp_path / "export" / "demos"
    key = "observation.images.cam_wrist"
    info = json.loads((copy / "meta/info.json").read_text())
    assert info["features"][key]["info"]["video.codec"] == "av1"
    eps = pq.read_table(copy / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    rows = pq.read_table(copy / "data/chunk-000/file-000.parquet").to_pylist()
    with av.open(str(copy / "videos" / key / "chunk-000/file-000.mp4")) as c:
        s = c.streams.video[0]
        assert s.codec_context.name in ("libdav1d", "av1", "libaom-av1")
        pts = np.asarray([float(f.pts * s.time_base) for f in c.decode(s)])
    for r in rows:
        at = eps[r["episode_index"]][f"videos/{key}/from_timestamp"] + r["timestamp"]
        assert np.min(np.abs(pts - at)) < 1e-4
    assert len(pts) == len(rows)
    for e in eps:
        assert json.loads(e["bpp/metadata"])["bpp.episode"]["task"] == TASK
        assert e[f"videos/{key}/to_timestamp"] > e[f"videos/{key}/from_timestamp"]


def test_an_export_that_fails_after_some_episodes_leaves_nothing_and_never_overwrites(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    src = _sim_like(tmp_path / "demos")
    # A third episode, sorted last, whose wrist camera is missing: found only after two
    # episodes' rows and video frames are already in the partial export.
    with McapEpisodeWriter(src / "demo-c.mcap") as w:
        for i in range(10):
            t = i * NS // 10
            img = encode_jpeg(np.zeros((32, 32, 3), np.uint8), 90)
            w.write("/cam_top/image/compressed", m.COMPRESSED_IMAGE, t, m.compressed_image(t, img))
    dest = tmp_path / "export"
    assert _export(src, dest, "--video-codec", "h264") == 1
    err = capsys.readouterr().err
    assert "demo-c.mcap: camera /cam_wrist/image/compressed not found" in err
    assert not dest.exists() and list(tmp_path.iterdir()) == [src]  # no .part either

    (src / "demo-c.mcap").unlink()
    assert _export(src, dest, "--video-codec", "h264") == 0
    info = (dest / "demos" / "meta/info.json").read_bytes()
    assert _export(src, dest, "--video-codec", "h264") != 0  # refused, not overwritten
    assert "already exists" in capsys.readouterr().err
    assert (dest / "demos" / "meta/info.json").read_bytes() == info


@pytest.mark.parametrize("fmt", [f for f in FORMATS if f != "mcap"])
def test_bags_export_their_streams_and_keyframes(
    tmp_path: Path, fmt: Format, capsys: pytest.CaptureFixture[str]
) -> None:
    spec = EpisodeSpec(
        duration_s=2.0, camera_hz=10, state_hz=10, action_topics=("/joint_commands",)
    )
    ep = write_any(episode_path(tmp_path / "bags", "run", fmt), fmt, spec)
    write_keyframes(ep, "drawer_search", (NS,))
    dest = tmp_path / "export"
    # No /action and no topic named like one: the line says which flag fixes it.
    assert _export(tmp_path / "bags", dest, task="drawer_search") == 1
    assert "--action-topic" in capsys.readouterr().err and not dest.exists()
    flags = ("--action-topic", "/joint_commands", "--camera", "/cam_wrist/image/compressed")
    assert (
        _export(tmp_path / "bags", dest, *flags, "--video-codec", "h264", task="drawer_search") == 0
    )
    copy = dest / "bags"
    with open_episode(copy / "episode_000000") as got, open_episode(ep) as want:
        assert sorted(got.image_topics()) == ["/cam_wrist"]
        acts = [m.position.tolist() for _, m in got.reader.iter_topic("/action")]
        ref = [m.position.tolist() for _, m in want.reader.iter_topic("/joint_commands")]
        assert np.allclose(acts, ref, atol=1e-6)  # float32 columns
        t = int(got.step_times()[5])
        frame = got.frames("/cam_wrist", [t])[t].rgb().astype(int)
        src_t = int(want.topics["/cam_wrist/image/compressed"].times_ns[5])
        src_frame = want.frames("/cam_wrist/image/compressed", [src_t])[src_t].rgb().astype(int)
        assert np.abs(frame - src_frame).mean() < 8
    assert exported_keyframes(copy / "episode_000000", "drawer_search").tolist() == [NS]


def test_aloha_exports_with_hdf5_names_and_an_ambiguous_action_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ep = write_aloha(tmp_path / "aloha" / "episode_0.hdf5", AlohaSpec(steps=20, rate_hz=10.0))
    dest = tmp_path / "export"
    flags = ("--camera", "/observations/images/cam_high", "--video-codec", "h264")
    assert _export(tmp_path / "aloha", dest, *flags, task="drawer_search") == 1
    assert "no sidecar" in capsys.readouterr().err  # exported unmarked, reported
    with open_episode(dest / "aloha" / "episode_000000") as got, open_episode(ep) as want:
        assert got.image_topics() == ["/cam_high"]
        for topic in ("/action", "/joint_states"):
            a = [m.position.tolist() for _, m in got.reader.iter_topic(topic)]
            b = [m.position.tolist() for _, m in want.reader.iter_topic(topic)]
            assert np.allclose(a, b, atol=1e-6), topic
    # Two topics named like actions and no flag: refused with both listed.
    spec = EpisodeSpec(
        duration_s=1.0, camera_hz=10, state_hz=10, action_topics=("/action_a", "/action_b")
    )
    write_any(tmp_path / "two" / "ep.mcap", "mcap", spec)
    assert _export(tmp_path / "two", dest, task="drawer_search") == 1
    err = capsys.readouterr().err
    assert "/action_a, /action_b" in err and "--action-topic" in err


def test_lerobot_loads_the_export(tmp_path: Path) -> None:
    """LeRobot's own reader (0.4: `LeRobotDataset`, the pyav video backend) on the export."""
    pytest.importorskip("lerobot")
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    src = _sim_like(tmp_path / "demos")
    assert _export(src, tmp_path / "export") == 0
    ds = LeRobotDataset("local/demos", root=tmp_path / "export" / "demos", video_backend="pyav")
    assert len(ds) == 60 and ds.meta.total_episodes == 2 and ds.fps == 10
    item = ds[16]
    assert bool(item["bpp_keyframe_" + TASK]) and item["task"] == TASK
    assert tuple(item["observation.images.cam_top"].shape) == (3, 32, 32)


def test_off_grid_times_and_one_joint_keep_their_values(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Rows off the 1/fps grid (a lab's jittery clock, absolute ns) keep their times: the
    video has a frame at each row's time; a 1-D vector is a scalar column, as LeRobot
    stores shape [1]; a camera slower than the actions is said to repeat frames."""
    rng = np.random.default_rng(0)
    d = tmp_path / "lab"
    d.mkdir()
    t0 = 1_700_000_000 * NS
    with McapEpisodeWriter(d / "run.mcap") as w:
        for i in range(40):
            t = t0 + i * NS // 20 + int(rng.integers(-3, 4)) * 1_000_000
            w.write("/joint_states", m.JOINT_STATE, t, m.joint_state(t, ["a"], [0.1 * i]))
            w.write("/action", m.JOINT_STATE, t, m.joint_state(t, ["a"], [1 + 0.1 * i]))
            if i % 2 == 0:
                img = np.full((32, 32, 3), 6 * i, np.uint8)
                cam = m.compressed_image(t, encode_jpeg(img, 95))
                w.write("/cam/image/compressed", m.COMPRESSED_IMAGE, t, cam)
    assert _export(d, tmp_path / "out", "--video-codec", "h264", task="drawer_search") == 1
    out = capsys.readouterr().out
    assert "40 frames at 20 fps" in out and "/cam/image/compressed runs at 10 Hz" in out
    copy = tmp_path / "out" / "lab"
    table = pq.read_table(copy / "data/chunk-000/file-000.parquet")
    assert str(table.schema.field("action").type) == "float"
    with open_episode(copy / "episode_000000") as got, open_episode(d / "run.mcap") as src:
        a, b = got.step_times(), src.step_times()
        # The reader puts times within 1% of a period of the grid on it (float32 noise).
        assert np.abs((a - a[0]) - (b - b[0])).max() <= 0.01 * NS / 20
        acts = [float(msg.position[0]) for _, msg in got.reader.iter_topic("/action")]
        assert np.allclose(acts, [1 + 0.1 * i for i in range(40)], atol=1e-6)
        frames = got.frames("/cam", [int(t) for t in a])
        levels = [float(frames[int(t)].rgb().mean()) for t in a]
        assert np.allclose(levels, [6 * (i - i % 2) for i in range(40)], atol=3)


def test_a_lerobot_copy_trains_from_its_column_without_sidecars(tmp_path: Path) -> None:
    """The LeRobot -> LeRobot copy: bpp-train reads the sidecar's keyframe times back."""
    root = write_lerobot(tmp_path / "src" / "ds", LeRobotSpec(version="v3.0"))
    write_keyframes(root / "episode_000000", "drawer_search", (NS, 2_050_000_000))
    assert _export(root, tmp_path / "export", task="drawer_search") == 1  # ep 1 unlabeled
    copy = tmp_path / "export" / "ds"
    got = exported_keyframes(copy / "episode_000000", "drawer_search")
    assert got is not None and got.tolist() == [NS, 2_050_000_000]
    # Episode 1 had no sidecar: unmarked, and not taken for "labeled, no keyframes".
    assert exported_keyframes(copy / "episode_000001", "drawer_search") is None
    assert exported_keyframes(copy / "episode_000000", "other_task") is None
    assert exported_keyframes(root / "episode_000000", "drawer_search") is None


@pytest.mark.slow
def test_bpp_train_runs_on_the_export_with_no_sidecar(tmp_path: Path) -> None:
    from tests.trainer.factory import TINY
    from trainer.cli import main as train_main

    src = _sim_like(tmp_path / "demos")
    assert _export(src, tmp_path / "export", "--video-codec", "h264") == 0
    copy = tmp_path / "export" / "demos"
    assert not list(copy.rglob("*.keyframes.json"))
    run = tmp_path / "run"
    args = [str(copy), "--task", TASK, "--method", "bpp", "--out", str(run), "--steps", "2"]
    assert train_main([*args, "--ckpt-every", "2", *TINY]) == 0
    saved = json.loads((run / "config.json").read_text())
    cfg = saved["config"]
    assert (cfg["action_topic"], cfg["proprio_topic"]) == ("/action", "/joint_states")
    assert saved["cameras"] == ["/cam_top", "/cam_wrist"]
