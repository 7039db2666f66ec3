"""The frame cache filled by `--num-workers` processes (trainer/data/cache_fill.py): the same
frames as the serial build, only the selected cameras decoded, a bad episode still reported
and skipped by the load, progress lines with the decode rate, and the hint off a serial
build of many episodes. Episodes are written with the real writers (mcap, pyarrow/PyAV)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from data_schemas.tasks import get_task
from tests.episode_factory import EpisodeSpec, write_episode
from tests.formats_factory import LeRobotSpec, video_key, write_lerobot
from trainer.core.config import TrainConfig
from trainer.data.cache_fill import HINT_AT, fill
from trainer.train.loop import load_episodes

TASK = get_task("fixed_password")


def _cfg(workers: int, **kw: object) -> TrainConfig:
    return TrainConfig(method="current", image_size=16, num_workers=workers).replace(**kw)


def _frames(eps: list) -> list[np.ndarray]:
    return [np.asarray(c.frames) for e in eps for c in e.cameras]


def test_two_workers_cache_the_same_frames_as_one_and_only_the_chosen_camera(tmp_path, capsys):
    spec = LeRobotSpec(version="v3.0", episodes=3, cams=("cam_high", "cam_left_wrist"))
    data = write_lerobot(tmp_path / "ds", spec)
    cfg = _cfg(2, cameras=(video_key("cam_high"),))
    eps, cams = load_episodes([data], cfg, TASK, tmp_path / "cache2")
    out = capsys.readouterr().out
    assert cams == ("/cam_high",)  # the column, as the reader names its topic
    assert "episode 0/3 to decode into the frame cache, 2 worker processes" in out
    assert "episode 3/3 decoded (" in out and "frames/s)" in out
    # every entry the workers wrote is the chosen camera's; the wrist camera was not decoded
    entries = sorted(p.name for p in (tmp_path / "cache2").rglob("*.u8"))
    assert len(entries) == 3 and all("cam_high" in n for n in entries)

    serial, _ = load_episodes([data], _cfg(0, cameras=cfg.cameras), TASK, tmp_path / "cache1")
    assert [e.sha256 for e in eps] == [e.sha256 for e in serial]
    for a, b in zip(_frames(eps), _frames(serial), strict=True):
        np.testing.assert_array_equal(a, b)
    # a second run finds everything cached: nothing goes to workers
    again, _ = load_episodes([data], cfg, TASK, tmp_path / "cache2")
    assert "worker processes" not in capsys.readouterr().out
    assert not any(c.built for e in again for c in e.cameras)


def test_a_bad_episode_among_parallel_ones_is_reported_once_and_skipped(tmp_path, capsys):
    data = tmp_path / "data"
    for i in range(3):
        write_episode(data / f"ep_{i}.mcap", "mcap", EpisodeSpec(duration_s=2.0, seed=i))
    (data / "ep_1.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64)  # a truncated file
    eps, _ = load_episodes([data], _cfg(2), TASK, tmp_path / "cache")
    captured = capsys.readouterr()
    assert sorted(e.path.name for e in eps) == ["ep_0.mcap", "ep_2.mcap"]
    assert captured.err.count("ep_1.mcap") >= 1
    assert "1 of 3 episodes skipped" in captured.err
    # the truncated file hashes, so it went to a worker too, which decoded nothing from it
    assert "episode 3/3 decoded" in captured.out
    assert "loaded, 2 decoded into the frame cache" in captured.out


@pytest.mark.parametrize("workers", [0, 1])
def test_a_serial_build_of_many_episodes_says_how_to_parallelise(tmp_path, capsys, workers):
    data = tmp_path / "data"
    paths = [
        write_episode(data / f"ep_{i}.mcap", "mcap", EpisodeSpec(duration_s=0.5, seed=i))
        for i in range(HINT_AT)
    ]
    pre = fill(paths, ("/cam_top/image/compressed",), 16, tmp_path / "cache", workers)
    assert set(pre.shas) == set(paths) and pre.decoded == 0
    out = capsys.readouterr().out
    assert f"{HINT_AT} episodes to decode into the frame cache in this process" in out
    assert "--num-workers N decodes N at once" in out
    # fewer than HINT_AT: no line
    fill(paths[:2], ("/cam_top/image/compressed",), 16, tmp_path / "cache", workers)
    assert capsys.readouterr().out == ""


def test_fill_returns_hashes_the_load_reuses(tmp_path, monkeypatch):
    data = tmp_path / "data"
    for i in range(2):
        write_episode(data / f"ep_{i}.mcap", "mcap", EpisodeSpec(duration_s=1.0, seed=i))
    import trainer.data.episodes as episodes

    calls: list[Path] = []
    real = episodes.episode_sha256
    monkeypatch.setattr(episodes, "episode_sha256", lambda p: calls.append(p) or real(p))
    eps, _ = load_episodes([data], _cfg(0), TASK, tmp_path / "cache")
    assert len(eps) == 2 and calls == []  # hashed once, by the prefill pass
    assert {e.sha256 for e in eps} == {real(e.path) for e in eps}


def test_workers_in_help_say_they_decode_the_cache(capsys):
    from trainer.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    help_text = " ".join(capsys.readouterr().out.split())
    assert "--num-workers" in help_text and "frame cache" in help_text
