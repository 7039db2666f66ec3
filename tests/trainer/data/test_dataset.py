"""Samples per method: shapes, padding masks, latency masking, errors, frame cache."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from data_schemas.errors import BppError
from data_schemas.tasks import get_task
from tests.trainer.factory import NS, make_dataset_dir, write_episode, write_sidecar
from trainer.core.config import make_config
from trainer.data.episodes import DatasetError
from trainer.data.frame_cache import cached_frames, entry_paths
from trainer.train.loop import build_dataset

TASK = get_task("fixed_password")


def _ds(d: Path, tmp: Path, method: str, **kw):
    cfg = make_config(
        "small", task=TASK.name, method=method, image_size=32, chunk=8, latency_s=0.5, **kw
    )
    ds, cams = build_dataset([d], cfg, TASK, tmp / "cache")
    return ds, cams


@pytest.mark.parametrize("method", ["current", "naive", "ptp", "bpp", "oracle"])
def test_sample_shapes_and_masks_per_method(dataset_dir, tmp_path, method):
    ds, cams = _ds(dataset_dir, tmp_path, method)
    assert len(cams) == 2
    # The window is sized from the data: 3 s episodes at the task's 1 s stride.
    T = {"naive": 3, "ptp": 3}.get(method, 0)
    K = 3 if method == "bpp" else 0
    assert (ds.stats.history_len, ds.stats.max_keyframes) == (T, K)
    assert ds.stats.oracle_dim == (3 if method == "oracle" else 0)
    # 3 episodes x 3 s x 15 Hz frames (all before the last action).
    assert len(ds) == 135
    r = ds[0]
    assert r["actions"].shape == (8, 3) and r["action_mask"].all()
    assert r["hist"].shape == (T, 2) and r["kf"].shape == (K, 2)
    assert r["task"].tolist() == [1.0, 0.0]
    last = ds[44]  # the last frame of episode 0: the chunk runs past the end
    assert last["action_mask"].sum() < 8 and last["action_mask"][0]
    batch = ds.collate([ds[i] for i in range(0, 40, 5)])
    assert batch["cur"].shape == (8, 2) and len(batch["frames"]) == 2
    assert batch["frames"][0].shape[1:] == (32, 32, 3)
    if method in ("naive", "ptp"):
        # Replicate padding: slots before the start show the first frame and count as real.
        assert ds[0]["hist_valid"].all() and (ds[0]["hist"] == ds[0]["cur"]).all()
        assert ds[44]["hist_valid"].all()
        assert (ds[44]["hist"][0] == ds[0]["cur"]).all()  # t-3 s < start: the first frame
        assert batch["past_actions"].shape == (8, T, 3)


def test_mask_padding_ablation_marks_slots_before_the_start(dataset_dir, tmp_path):
    ds, _ = _ds(dataset_dir, tmp_path, "naive", history_pad="mask")
    assert not ds[0]["hist_valid"].any()  # t = episode start: all history is padding
    assert ds[44]["hist_valid"].sum() == 2  # t = 2.93 s: only t-1 s and t-2 s exist


def test_bpp_keyframes_are_latency_masked(dataset_dir, tmp_path):
    ds, _ = _ds(dataset_dir, tmp_path, "bpp")
    ep_of = ds.index["ep"]
    for i in range(len(ds)):
        e = ds.eps[int(ep_of[i])]
        t = int(e.cameras[0].times_ns[i - int(np.flatnonzero(ep_of == ep_of[i])[0])])
        n_expected = int((e.keyframes_ns <= t - NS // 2).sum())
        assert int(ds[i]["kf_valid"].sum()) == n_expected
        assert not ds[i]["kf_valid"][n_expected:].any()


def test_collate_loads_each_distinct_frame_once_and_never_padding(dataset_dir, tmp_path):
    ds, _ = _ds(dataset_dir, tmp_path, "bpp")
    items = [ds[44]] * 4  # same sample: one current frame, 2 real keyframes (of 3 slots)
    batch = ds.collate(items)
    assert batch["frames"][0].shape[0] == 1 + int(items[0]["kf_valid"].sum())


def test_frame_cache_is_reused_and_rebuilt_when_the_episode_changes(tmp_path):
    from data_schemas.hashing import episode_sha256
    from data_schemas.readers import open_episode

    ep = write_episode(tmp_path / "a.mcap", seed=1)
    cam = "/cam_wrist/image/compressed"
    with open_episode(ep) as e:
        first = cached_frames(e, episode_sha256(ep), cam, 24, tmp_path / "c")
        again = cached_frames(e, episode_sha256(ep), cam, 24, tmp_path / "c")
    assert first.built and not again.built
    assert np.array_equal(np.asarray(first.frames), np.asarray(again.frames))
    assert first.frames.shape == (45, 24, 24, 3)
    write_episode(ep, seed=2)  # new content, same path
    with open_episode(ep) as e:
        fresh = cached_frames(e, episode_sha256(ep), cam, 24, tmp_path / "c")
    assert fresh.built
    # A damaged entry (truncated data) is rebuilt too.
    data, meta = entry_paths(tmp_path / "c", episode_sha256(ep), cam, 24)
    data.write_bytes(data.read_bytes()[:100])
    with open_episode(ep) as e:
        assert cached_frames(e, episode_sha256(ep), cam, 24, tmp_path / "c").built
    assert json.loads(meta.read_text())["count"] == 45


def test_missing_and_stale_sidecars_and_non_sim_oracle_give_clear_errors(tmp_path):
    d = tmp_path / "eps"
    d.mkdir()
    ep = write_episode(d / "x.mcap", seed=3, ground_truth=False)
    with pytest.raises(DatasetError, match=r"no sidecar.*bpp-label"):
        _ds(d, tmp_path, "bpp")
    with pytest.raises(DatasetError, match="no /bpp/ground_truth"):
        _ds(d, tmp_path, "oracle")
    write_sidecar(ep, TASK.name, (1.0,))
    write_episode(ep, seed=4, ground_truth=False)  # re-recorded after labeling
    with pytest.raises(DatasetError, match="sha256 mismatch"):
        _ds(d, tmp_path, "bpp")


def test_human_reviewed_keyframes_are_used_as_they_are(tmp_path):
    d = tmp_path / "eps"
    d.mkdir()
    ep = write_episode(d / "h.mcap", seed=5, keyframes_s=(0.4, 0.8, 1.2, 1.6, 2.0))
    write_sidecar(ep, TASK.name, (0.4, 0.8, 1.2, 1.6, 2.0), source="human")
    ds, _ = _ds(d, tmp_path, "bpp")
    assert ds.stats.max_keyframes == 5  # no cap applied on top of the labels


def test_no_episodes_is_an_error(tmp_path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(BppError, match="no episodes"):
        _ds(tmp_path / "empty", tmp_path, "current")


def test_more_episodes_give_more_samples(tmp_path):
    d = make_dataset_dir(tmp_path, n=4)
    ds, _ = _ds(d, tmp_path, "current")
    assert len(ds) == 4 * 45


def test_batch_plan_is_a_pure_function_of_seed_and_step_and_groups_episodes():
    from trainer.data.dataset import BatchPlan

    ep_of = np.repeat(np.arange(6), 20)
    a = BatchPlan(120, 16, seed=3, episode_of=ep_of, group=4)
    b = BatchPlan(120, 16, seed=3, episode_of=ep_of, group=4)
    assert np.array_equal(a.batch(17), b.batch(17))  # no hidden state: resume-safe
    assert not np.array_equal(a.batch(0), BatchPlan(120, 16, seed=4).batch(0))
    epoch = np.concatenate([a.batch(s) for s in range(a.per_epoch)])
    assert np.unique(epoch).size == epoch.size == 112  # each sample once (tail dropped)
    for s in range(a.per_epoch):
        assert np.unique(ep_of[a.batch(s)]).size <= 4  # runs of 4 from one episode
    r0 = BatchPlan(120, 16, 3, rank=0, world=2).batch(5)
    r1 = BatchPlan(120, 16, 3, rank=1, world=2).batch(5)
    assert sorted([*r0, *r1]) == sorted(BatchPlan(120, 16, 3).batch(5))


def test_a_truncated_episode_is_reported_and_skipped(tmp_path, capsys):
    d = tmp_path / "eps"
    d.mkdir()
    write_episode(d / "good.mcap", seed=1)
    bad = write_episode(d / "bad.mcap", seed=2)
    bad.write_bytes(bad.read_bytes()[: bad.stat().st_size // 2])
    ds, _ = _ds(d, tmp_path, "current")
    assert [e.path.name for e in ds.eps] == ["good.mcap"]
    err = capsys.readouterr().err
    assert "skipping" in err and "bad.mcap" in err


def test_paper_window_keeps_the_tasks_table(dataset_dir, tmp_path):
    ds, _ = _ds(dataset_dir, tmp_path, "naive", history_window="paper")
    assert (ds.stats.history_len, ds.stats.history_horizon_s) == (4, 4.0)


def test_an_unset_latency_is_resolved_from_the_sidecars_and_saved(dataset_dir, tmp_path, capsys):
    """The fixture's sidecars name the stub: Delta 0, said on stderr; --latency wins."""
    cfg = make_config("small", task=TASK.name, method="bpp", image_size=32, chunk=8)
    assert cfg.latency_s is None
    ds, _ = build_dataset([dataset_dir], cfg, TASK, tmp_path / "cache")
    assert ds.cfg.latency_s == 0.0 and "keyframe latency 0 s" in capsys.readouterr().err
    given = cfg.replace(latency_s=2.0)
    ds2, _ = build_dataset([dataset_dir], given, TASK, tmp_path / "cache")
    assert ds2.cfg.latency_s == 2.0 and capsys.readouterr().err == ""


def test_stats_keep_the_saved_field_order_and_read_back_equal():
    """`Stats` is `Normalization` plus `InputSizes`; its JSON keeps the key order of the
    runs saved before the split, and positional arguments keep their meaning."""
    from trainer.data.dataset import Stats

    st = Stats((0.0, 1.0), (1.0, 2.0), (0.5,), (1.0,), 2, 0, 3, 0, 4.0, 1.0, 50.0, 15.0)
    assert list(st.to_json()) == [
        "action_mean", "action_std", "proprio_mean", "proprio_std", "task_dim", "oracle_dim",
        "max_keyframes", "history_len", "history_horizon_s", "history_stride_s",
        "control_rate_hz", "obs_rate_hz",
    ]  # fmt: skip
    assert (st.action_dim, st.proprio_dim, st.max_keyframes, st.obs_rate_hz) == (2, 1, 3, 15.0)
    assert Stats.from_json(json.loads(json.dumps(st.to_json())), "stats") == st
