"""Which streams bpp-train reads (trainer/data/sources.py): --action-topic, --proprio-topic and
--camera by topic or by the format's own names, refusals of two candidates, and errors in
each format's words. Episodes are written with the real writers (mcap, rosbags, h5py,
pyarrow/PyAV); training runs are a few steps of the tiny model."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pyarrow.parquet as pq
import pytest

from data_schemas import messages as M
from data_schemas.images import encode_jpeg
from data_schemas.readers import open_episode
from data_schemas.writer import McapEpisodeWriter
from tests.episode_factory import FORMATS, EpisodeSpec, episode_path, write_episode
from tests.formats_factory import AlohaSpec, LeRobotSpec, write_aloha, write_lerobot
from tests.trainer.factory import TINY
from trainer.cli import main
from trainer.core.config import TrainConfig
from trainer.data.sources import ACTION, PER_EPISODE, PROPRIO, AmbiguousStream, pick_topic

JPEG = encode_jpeg(np.zeros((8, 8, 3), np.uint8), 90)
COMMANDS = EpisodeSpec(duration_s=2.0, signal=None, action_topics=("/joint_commands",))


def _dataset(folder: Path, fmt: str, spec: EpisodeSpec, n: int = 2) -> Path:
    for i in range(n):
        write_episode(episode_path(folder, f"ep_{i}", fmt), fmt, spec)  # type: ignore[arg-type]
    return folder


def _train(data: Path, out: Path, *extra: str) -> int:
    args = [str(data), "--task", "fixed_password", "--method", "current", "--out", str(out)]
    return main([*args, *TINY, "--steps", "2", "--chunk", "4", *extra])


def _config(run: Path) -> dict[str, object]:
    doc = json.loads((run / "config.json").read_text())
    assert isinstance(doc, dict)
    return doc


@pytest.mark.parametrize("fmt", FORMATS)
def test_commands_on_joint_commands_train_with_one_flag(fmt, tmp_path, capsys):
    data = _dataset(tmp_path / "data", fmt, COMMANDS)
    assert _train(data, tmp_path / "refused") == 1
    err = capsys.readouterr().err
    assert "no /action topic; training needs recorded actions" in err
    assert "/joint_commands" in err and "--action-topic TOPIC" in err

    run = tmp_path / "run"
    assert _train(data, run, "--action-topic", "/joint_commands") == 0
    out = capsys.readouterr().out
    cfg = _config(run)["config"]
    assert isinstance(cfg, dict)
    assert (cfg["action_topic"], cfg["proprio_topic"]) == ("/joint_commands", "/joint_states")
    # The start-of-run summary is on stdout although it is not a terminal.
    assert "bpp-train: 2 of 2 episodes (2 train, none held out)" in out
    assert "actions: topic /joint_commands, 4-D at 50 Hz" in out
    assert "proprio: topic /joint_states, 4-D at 50 Hz" in out
    assert "cameras: /cam_top/image/compressed, /cam_wrist/image/compressed (10 Hz)" in out


def test_two_action_candidates_are_refused_with_one_line(tmp_path, capsys):
    spec = EpisodeSpec(duration_s=2.0, signal=None, action_topics=("/left/action", "/right/action"))
    data = _dataset(tmp_path / "data", "bag1", spec)
    assert _train(data, tmp_path / "refused") == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1  # the refusal, not one skip line per episode
    assert err[0].startswith("bpp-train: ")
    assert "ep_0.bag: 2 topics could be the actions: /left/action, /right/action" in err[0]
    assert err[0].endswith("pass --action-topic with one of them")
    assert _train(data, tmp_path / "run", "--action-topic", "/right/action") == 0
    cfg = _config(tmp_path / "run")["config"]
    assert isinstance(cfg, dict) and cfg["action_topic"] == "/right/action"


def test_a_named_topic_that_is_missing_names_the_flag_and_the_choices(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", "mcap", COMMANDS)
    with open_episode(path) as ep:
        with pytest.raises(Exception, match=r"no topic /joint_command \(--action-topic\)") as e:
            pick_topic(ep, ACTION, "/joint_command")
        assert "/joint_commands, /joint_states" in str(e.value)
        assert "Fix --action-topic" in str(e.value)
        with pytest.raises(Exception, match="is not a vector topic"):
            pick_topic(ep, ACTION, "/cam_top/image/compressed")
        # The proprio default skips the action topic: /joint_states is still found.
        assert pick_topic(ep, PROPRIO, None, exclude="/joint_commands") == "/joint_states"


def test_two_joint_state_topics_without_the_conventional_one_are_refused(tmp_path):
    path = tmp_path / "ep.mcap"
    with McapEpisodeWriter(path) as w:
        for i in range(10):
            t = i * 100_000_000
            w.write("/cam/compressed", M.COMPRESSED_IMAGE, t, M.compressed_image(t, JPEG))
            for topic in ("/action", "/left/joints", "/right/joints"):
                w.write(topic, M.JOINT_STATE, t, M.joint_state(t, ["j"], [0.1 * i]))
    with open_episode(path) as ep:
        with pytest.raises(AmbiguousStream) as e:
            pick_topic(ep, PROPRIO, None, exclude="/action")
        assert str(e.value) == (
            f"{path}: 2 topics could be the joint states: /left/joints, /right/joints; "
            "pass --proprio-topic with one of them"
        )
        assert pick_topic(ep, PROPRIO, "/left/joints", exclude="/action") == "/left/joints"


def test_old_runs_keep_their_per_episode_pick(tmp_path):
    saved = TrainConfig().to_json()
    del saved["action_topic"], saved["proprio_topic"]
    cfg = TrainConfig.from_json(saved, "config.json")
    assert (cfg.action_topic, cfg.proprio_topic) == (PER_EPISODE, PER_EPISODE)
    spec = EpisodeSpec(duration_s=1.0, signal=None, action_topics=("/a/action", "/b/action"))
    path = write_episode(tmp_path / "ep.mcap", "mcap", spec)
    with open_episode(path) as ep:
        # The rule old runs were trained with: the first candidate by name, no refusal.
        assert pick_topic(ep, ACTION, PER_EPISODE) == "/a/action"


def _drop_lerobot_column(root: Path, column: str, rename: str | None = None) -> None:
    """Remove (or rename) `column` in a v2.1 dataset's rows and features."""
    for p in sorted((root / "data").rglob("*.parquet")):
        table = pq.read_table(p)
        if rename is None:
            table = table.drop_columns([column])
        else:
            table = table.rename_columns([rename if c == column else c for c in table.column_names])
        pq.write_table(table, p)
    info = json.loads((root / "meta" / "info.json").read_text())
    feat = info["features"].pop(column)
    if rename is not None:
        info["features"][rename] = feat
    (root / "meta" / "info.json").write_text(json.dumps(info))


def test_lerobot_without_action_names_the_column_and_the_flag(tmp_path, capsys):
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(duration_s=2.0, cams=("top",)))
    _drop_lerobot_column(root, "action")
    assert _train(root, tmp_path / "refused") == 1
    err = capsys.readouterr().err
    assert "episode_000000: no action column in " in err
    assert "episode_000000.parquet; training needs recorded actions" in err
    assert "Columns with vectors: observation.state. Add it or pass --action-topic COLUMN." in err
    assert "/action" not in err  # the column's name, not the topic it maps to


def test_lerobot_columns_and_cameras_are_named_as_users_know_them(tmp_path, capsys):
    root = write_lerobot(tmp_path / "ds", LeRobotSpec(duration_s=2.0, cams=("top", "wrist")))
    _drop_lerobot_column(root, "action", rename="commands")
    run = tmp_path / "run"
    flags = ["--action-topic", "commands", "--proprio-topic", "observation.state"]
    assert _train(root, run, *flags, "--camera", "observation.images.top") == 0
    doc = _config(run)
    cfg = doc["config"]
    assert isinstance(cfg, dict)
    assert (cfg["action_topic"], cfg["proprio_topic"]) == ("/commands", "/joint_states")
    assert doc["cameras"] == ["/top"]
    out = capsys.readouterr().out
    assert "actions: column commands, 6-D at 10 Hz" in out
    assert "proprio: column observation.state, 6-D at 10 Hz" in out
    assert "cameras: observation.images.top (10 Hz)" in out
    assert _train(root, tmp_path / "bad", "--action-topic", "command") == 1
    err = capsys.readouterr().err
    assert "no column command (--action-topic) in " in err and "Fix --action-topic" in err


def test_aloha_keys_select_streams_and_missing_action_names_the_hdf5_path(tmp_path, capsys):
    for i in range(2):
        write_aloha(tmp_path / "data" / f"episode_{i}.hdf5", AlohaSpec(steps=60, episode=i))
    run = tmp_path / "run"
    flags = ["--proprio-topic", "/observations/qpos", "--camera", "/observations/images/cam_high"]
    assert _train(tmp_path / "data", run, *flags) == 0
    doc = _config(run)
    assert doc["cameras"] == ["/cam_high"]
    assert "proprio: HDF5 dataset /observations/qpos, 14-D" in capsys.readouterr().out
    for i in range(2):
        with h5py.File(tmp_path / "data" / f"episode_{i}.hdf5", "a") as f:
            del f["action"]
    assert _train(tmp_path / "data", tmp_path / "refused") == 1
    err = capsys.readouterr().err
    assert "episode_0.hdf5: no /action HDF5 dataset; training needs recorded actions" in err
    assert "Pass --action-topic PATH." in err


def test_the_recorded_topics_are_what_the_run_is_loaded_and_evaluated_with(tmp_path):
    from data_schemas.tasks import get_task
    from trainer.policy.loaded import load_policy
    from trainer.train.loop import load_episodes

    data = _dataset(tmp_path / "data", "bag2_mcap", COMMANDS)
    run = tmp_path / "run"
    assert _train(data, run, "--action-topic", "/joint_commands") == 0
    saved = _config(run)["config"]
    cfg = TrainConfig.from_json(saved, "config.json")
    # No flag now: the run's config names the topic (as bpp-eval --offline loads it).
    eps, _ = load_episodes([data], cfg, get_task("fixed_password"), tmp_path / "cache")
    assert {e.sources.action for e in eps} == {"/joint_commands"}
    pc = load_policy(run).config
    assert (pc.action_topic, pc.proprio_topic) == ("/joint_commands", "/joint_states")


def test_an_episode_whose_pick_differs_from_the_first_is_skipped(tmp_path, capsys):
    data = tmp_path / "data"
    write_episode(data / "ep_0.mcap", "mcap", EpisodeSpec(duration_s=2.0, signal=None))
    other = EpisodeSpec(duration_s=2.0, signal=None, action_topics=("/arm/action",))
    write_episode(data / "ep_1.mcap", "mcap", other)
    assert _train(data, tmp_path / "run") == 0
    err = capsys.readouterr().err
    assert "ep_1.mcap: the actions would come from /arm/action, the other episodes' from " in err
    assert "/action; pass --action-topic" in err


def test_offline_eval_on_recordings_without_the_runs_topic_says_so(tmp_path, capsys):
    """bpp-eval has no --action-topic: its line names the run's topic and what to do."""
    from trainer.eval_cli import main as eval_main

    data = _dataset(tmp_path / "data", "mcap", COMMANDS, n=3)
    run = tmp_path / "run"
    assert _train(data, run, "--action-topic", "/joint_commands") == 0
    other = _dataset(tmp_path / "other", "mcap", EpisodeSpec(duration_s=2.0, signal=None))
    capsys.readouterr()
    assert eval_main([str(run), "--offline", str(other)]) == 1
    err = capsys.readouterr().err
    assert "no topic /joint_commands (the run's actions, bpp-train --action-topic)" in err
    assert "Evaluate on recordings that have it, or train a run on these." in err
    assert "Fix --action-topic" not in err
