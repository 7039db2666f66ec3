"""`bpp-eval RUN --offline`: held-out episodes kept by --val-episodes, the chunk error and
its keyframe split, the memory probe, determinism, DATA with --sidecars, clear errors."""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from data_schemas.sidecar import sidecar_path
from tests.formats_factory import LeRobotSpec, write_keyframes, write_lerobot
from tests.trainer.factory import TINY, make_dataset_dir, write_episode, write_sidecar
from trainer.cli import main as train_main
from trainer.eval_cli import main as eval_main
from trainer.offline.metrics import error_summary, mae_by_chunk_step, near_keyframes
from trainer.offline.predict import blank_memory, memory_present
from trainer.train.loop import heldout_indices

NS = 1_000_000_000
SAMPLES = ["--samples", "40"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A bpp and a current run on 4 episodes, 2 of them held out with --val-episodes."""
    root = tmp_path_factory.mktemp("offline")
    data = make_dataset_dir(root, n=4)
    out = {"data": data}
    for method in ("bpp", "current"):
        run = root / method
        args = [str(data), "--task", "fixed_password", "--method", method, "--out", str(run)]
        assert train_main([*args, *TINY, "--steps", "12", "--val-episodes", "2"]) == 0
        out[method] = run
    return out


def _doc(path: Path) -> dict:
    return json.loads(path.read_text())


def test_val_episodes_holds_out_that_many_and_records_them(runs):
    cfg = _doc(runs["bpp"] / "config.json")
    assert cfg["config"]["val_episodes"] == 2
    assert len(cfg["episodes"]) == 2
    held = cfg["val_episodes"]
    assert [Path(r["path"]).name for r in held] == ["ep_0.mcap", "ep_3.mcap"]
    assert all(Path(r["root"]) == runs["data"].resolve() and len(r["sha256"]) == 64 for r in held)
    assert heldout_indices(4, 0.0, 2) == [0, 3]
    assert heldout_indices(3, 0.5, 5) == [0, 2]  # one episode always trains
    assert heldout_indices(20, 0.05, 0) == []


def test_negative_val_episodes_is_a_usage_error(runs, tmp_path, capsys):
    args = [str(runs["data"]), "--task", "fixed_password", "--method", "current"]
    assert train_main([*args, "--out", str(tmp_path / "r"), "--val-episodes", "-1"]) == 2
    assert "--val-episodes must not be negative" in capsys.readouterr().err


def test_offline_bpp_on_its_held_out_episodes(runs, capsys):
    run = runs["bpp"]
    assert eval_main([str(run), "--offline", *SAMPLES]) == 0
    line = capsys.readouterr().out
    assert "bpp on 2 held-out episodes, 40 samples" in line and "offline_eval.json" in line
    doc = _doc(run / "offline_eval.json")
    assert doc["schema"] == "bpp.offline_eval/1" and doc["source"] == "held-out"
    assert [Path(e["path"]).name for e in doc["episodes"]] == ["ep_0.mcap", "ep_3.mcap"]
    assert not any(e["trained_on"] for e in doc["episodes"])
    assert doc["episodes"][0]["keyframes_s"] == [0.6, 1.6]
    ce = doc["chunk_error"]
    assert doc["samples"] == ce["samples"] == 40
    assert ce["mae"] > 0 and ce["mae_std"] > 0 and ce["rmse"] >= ce["mae"]
    assert len(ce["mae_per_dim"]) == doc["action_dim"] == 3
    assert len(ce["mae_std_by_chunk_step"]) == doc["chunk"] == 8
    kf = doc["keyframes"]
    assert kf["window_s"] == 1.0 and kf["episodes_with_keyframes"] == 2
    assert kf["near"]["samples"] + kf["elsewhere"]["samples"] == 40
    assert kf["near"]["samples"] > 0 and kf["elsewhere"]["samples"] > 0
    mp = doc["memory_probe"]
    assert mp["removed"] == "keyframes"
    # Keyframes at 0.6 s and 1.6 s are visible after the 0.5 s latency: most samples.
    assert 0 < mp["samples_with_memory"] < 40
    assert mp["change"] > 0 and mp["with_memory"]["change_std"] > mp["change_std"]
    assert mp["blanked_error"]["mae"] > 0
    png = run / doc["plot"]
    assert png.name == "offline_eval.png" and png.stat().st_size > 10_000


def test_offline_sampling_is_deterministic_for_a_seed(runs, tmp_path):
    run = runs["bpp"]
    a, b, c = (tmp_path / f"{n}.json" for n in "abc")
    assert eval_main([str(run), "--offline", *SAMPLES, "--seed", "3", "--out", str(a)]) == 0
    assert eval_main([str(run), "--offline", *SAMPLES, "--seed", "3", "--out", str(b)]) == 0
    assert eval_main([str(run), "--offline", *SAMPLES, "--seed", "4", "--out", str(c)]) == 0
    da, db, dc = _doc(a), _doc(b), _doc(c)
    assert da["sampler"]["seed"] == 3
    assert da["chunk_error"] == db["chunk_error"] and da["memory_probe"] == db["memory_probe"]
    assert da["chunk_error"]["mae"] != dc["chunk_error"]["mae"]
    assert (tmp_path / "a.png").exists()


def test_current_has_no_memory_so_the_probe_changes_nothing(runs):
    run = runs["current"]
    assert eval_main([str(run), "--offline", *SAMPLES]) == 0
    doc = _doc(run / "offline_eval.json")
    mp = doc["memory_probe"]
    assert mp["removed"] == "nothing" and mp["samples_with_memory"] == 0
    assert mp["change"] == 0.0 and mp["change_std"] == 0.0
    assert mp["blanked_error"] == {k: doc["chunk_error"][k] for k in mp["blanked_error"]}
    # Keyframes come from the sidecars beside the episodes even though current ignores them.
    assert doc["keyframes"]["episodes_with_keyframes"] == 2
    assert doc["chunk_error"]["mae"] > 0


def test_naive_probe_blanks_the_history_window(runs, tmp_path):
    run = tmp_path / "naive"
    args = [str(runs["data"]), "--task", "fixed_password", "--method", "naive", "--out", str(run)]
    assert train_main([*args, *TINY, "--steps", "4", "--val-episodes", "2"]) == 0
    assert eval_main([str(run), "--offline", *SAMPLES]) == 0
    mp = _doc(run / "offline_eval.json")["memory_probe"]
    assert mp["removed"] == "history window"
    # Every sample after the first frame had a window on other frames than the current one.
    assert mp["samples_with_memory"] >= 38 and mp["change"] > 0


def test_offline_data_with_sidecars_elsewhere(runs, tmp_path, capsys):
    """DATA whose sidecars live under a --sidecars folder (as bpp-label --out writes them)."""
    new, labels = tmp_path / "new", tmp_path / "labels"
    new.mkdir()
    for i, kfs in ((7, (0.8,)), (8, (0.5, 2.0))):
        ep = write_episode(new / f"ep_{i}.mcap", seed=i, keyframes_s=kfs)
        moved = sidecar_path(ep, "fixed_password", labels, new)
        moved.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(write_sidecar(ep, "fixed_password", kfs), moved)
    run, out = runs["bpp"], tmp_path / "o.json"
    assert eval_main([str(run), "--offline", str(new), "--out", str(out), *SAMPLES]) == 1
    err = capsys.readouterr().err
    assert "no usable episodes" in err and "no sidecar" in err
    args = [str(run), "--offline", str(new), "--sidecars", str(labels), "--out", str(out)]
    assert eval_main([*args, *SAMPLES]) == 0
    doc = _doc(out)
    assert doc["source"] == "data" and doc["sidecar_dir"] == str(labels)
    assert [Path(e["path"]).name for e in doc["episodes"]] == ["ep_7.mcap", "ep_8.mcap"]
    assert doc["episodes"][1]["keyframes_s"] == [0.5, 2.0] and doc["trained_on"] == 0
    assert doc["skipped"] == []
    # One episode without a sidecar: skipped with one line, named in the JSON, the rest scored.
    write_episode(new / "ep_9.mcap", seed=9)
    assert eval_main([*args, *SAMPLES]) == 0
    assert "bpp-eval: 1 of 3 episodes skipped" in capsys.readouterr().err
    skipped = _doc(out)["skipped"]
    assert len(skipped) == 1 and "ep_9.mcap: no sidecar" in skipped[0]
    assert (tmp_path / "o.png").exists()


def test_a_training_episode_in_data_is_flagged(runs, tmp_path, capsys):
    out = tmp_path / "t.json"
    argv = [str(runs["bpp"]), "--offline", str(runs["data"] / "ep_1.mcap"), "--out", str(out)]
    assert eval_main([*argv, *SAMPLES]) == 0
    assert _doc(out)["trained_on"] == 1 and _doc(out)["episodes"][0]["trained_on"]
    assert "1 of 1 episodes were trained on" in capsys.readouterr().err


def test_held_out_lerobot_episodes_with_sidecars_mirrored_from_a_parent_folder(tmp_path):
    """Virtual LeRobot episode paths, found under a folder above the dataset, with sidecars
    under --sidecars: evaluation finds the held-out episode and its sidecar again."""
    from data_schemas.readers import discover_items, open_episode

    data, labels = tmp_path / "data", tmp_path / "labels"
    write_lerobot(data / "ds", LeRobotSpec(episodes=3, cams=("top",), duration_s=2.0))
    for ep, root in discover_items([data]).episodes:
        with open_episode(ep) as e:
            start = e.start_ns
        write_keyframes(ep, "fixed_password", (start + NS // 2, start + NS), labels, root)
    run = tmp_path / "run"
    args = [str(data), "--task", "fixed_password", "--method", "bpp", "--out", str(run)]
    args += ["--sidecars", str(labels), "--val-episodes", "1", *TINY, "--steps", "4"]
    assert train_main(args) == 0
    held = _doc(run / "config.json")["val_episodes"]
    assert [Path(r["path"]).name for r in held] == ["episode_000000"]
    assert held[0]["root"] == os.path.abspath(data)
    assert eval_main([str(run), "--offline", *SAMPLES]) == 0
    doc = _doc(run / "offline_eval.json")
    assert doc["sidecar_dir"] == str(labels) and doc["episodes"][0]["keyframes_s"] == [0.5, 1.0]
    assert doc["memory_probe"]["removed"] == "keyframes" and doc["chunk_error"]["mae"] > 0


def test_errors_are_one_clear_line(runs, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert eval_main([str(empty), "--offline"]) == 1
    assert "not a bpp-train run (no checkpoint.json)" in capsys.readouterr().err
    assert eval_main([str(tmp_path / "nope"), "--offline"]) == 1
    assert "no such folder" in capsys.readouterr().err
    assert eval_main([str(runs["current"]), "--offline", str(empty), *SAMPLES]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no episodes found" in err[0]
    # A run that held nothing out: the fix is DATA or --val-episodes.
    run = tmp_path / "run"
    shutil.copytree(runs["current"], run)
    cfg = _doc(run / "config.json")
    cfg["val_episodes"] = []
    (run / "config.json").write_text(json.dumps(cfg))
    assert eval_main([str(run), "--offline"]) == 1
    assert "held out no episodes" in (e := capsys.readouterr().err) and "--val-episodes" in e
    del cfg["val_episodes"]
    (run / "config.json").write_text(json.dumps(cfg))
    assert eval_main([str(run), "--offline"]) == 1
    assert "records no held-out episodes" in capsys.readouterr().err


@pytest.mark.parametrize(
    "argv, msg",
    [
        (["--sidecars", "x"], "--sidecars needs --offline"),
        (["--offline", "--samples", "0"], "--samples must be at least 1"),
        (["--offline", "--keyframe-window", "nan"], "--keyframe-window"),
        (["--offline", "--videos", "1"], "need the simulator"),
    ],
)
def test_offline_usage_errors(tmp_path, capsys, argv, msg):
    assert eval_main([str(tmp_path), *argv]) == 2
    assert msg in capsys.readouterr().err


def _batch(T: int = 2, K: int = 2) -> dict:
    """Two samples, one camera: sample 0 has one keyframe and a window on other frames,
    sample 1 none and a window on its current frame."""
    return {
        "frames": [torch.zeros(4, 8, 8, 3, dtype=torch.uint8)],
        "cur": torch.tensor([[0], [1]]),
        "hist": torch.tensor([[[2], [3]], [[1], [1]]]),
        "hist_valid": torch.ones(2, T, dtype=torch.bool),
        "kf": torch.tensor([[[3], [0]], [[0], [0]]]),
        "kf_valid": torch.tensor([[True, False], [False, False]]),
        "proprio": torch.zeros(2, 1),
        "task": torch.zeros(2, 0),
        "oracle": torch.zeros(2, 0),
        "actions": torch.zeros(2, 3, 1),
        "action_mask": torch.ones(2, 3, dtype=torch.bool),
        "past_actions": torch.zeros(2, T, 1),
    }


def test_blank_memory_shows_an_episode_start():
    from trainer.core.config import METHODS

    b = _batch()
    bpp = blank_memory(b, METHODS["bpp"], "replicate")  # type: ignore[arg-type]
    assert not bpp["kf_valid"].any() and torch.equal(bpp["hist"], b["hist"])
    assert memory_present(b, bpp).tolist() == [True, False]  # type: ignore[arg-type]
    naive = blank_memory(b, METHODS["naive"], "replicate")  # type: ignore[arg-type]
    assert naive["hist"][:, :, 0].tolist() == [[0, 0], [1, 1]] and naive["hist_valid"].all()
    assert memory_present(b, naive).tolist() == [True, False]  # type: ignore[arg-type]
    masked = blank_memory(b, METHODS["naive"], "mask")  # type: ignore[arg-type]
    assert not masked["hist_valid"].any()
    assert memory_present(b, masked).tolist() == [True, True]  # type: ignore[arg-type]
    cur = blank_memory(b, METHODS["current"], "replicate")  # type: ignore[arg-type]
    assert memory_present(b, cur).tolist() == [False, False]  # type: ignore[arg-type]


def test_errors_weigh_only_unmasked_steps_and_scale_by_the_std():
    pred = np.zeros((2, 2, 2))
    target = np.ones((2, 2, 2))
    target[1] = 3.0
    mask = np.array([[True, True], [True, False]])
    std = np.array([1.0, 10.0])
    s = error_summary(pred, target, mask, std, np.array([True, True]))
    # normalized |diff|: sample 0 four entries of 1, sample 1 two entries of 3
    assert s["mae_std"] == pytest.approx(10 / 6)
    assert s["mae"] == pytest.approx((2 * 1 + 2 * 10 + 3 + 30) / 6)
    assert error_summary(pred, target, mask, std, np.array([False, False]))["mae"] is None
    steps = mae_by_chunk_step(pred, target, np.array([[True, False], [True, False]]))
    assert steps == [pytest.approx(2.0), None]


def test_near_keyframes_splits_by_distance_and_skips_unknown_episodes():
    t = np.array([0, 1, 2, 3, 0, 1]) * NS
    ep = np.array([0, 0, 0, 0, 1, 1])
    near, far = near_keyframes(t, ep, [np.array([2 * NS + NS // 2]), None], 0.6)
    assert near.tolist() == [False, False, True, True, False, False]
    assert far.tolist() == [True, True, False, False, False, False]
    near, far = near_keyframes(t, ep, [np.zeros(0, np.int64), np.array([0])], 1.0)
    assert near.tolist() == [False] * 4 + [True, True] and far.tolist() == [True] * 4 + [False] * 2
