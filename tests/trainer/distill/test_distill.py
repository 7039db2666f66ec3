"""bpp-distill on a small recorded sim set, and the detector as a labeler backend."""

from __future__ import annotations

import fcntl
import hashlib
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas import sidecar as sc
from data_schemas.readers import open_episode
from data_schemas.tasks import get_task
from labeler.cli import main as label_main
from labeler.scoring import ground_truth_series
from trainer.distill import load_detector
from trainer.distill.artifact import CONFIG, WEIGHTS
from trainer.distill.data import split_episodes
from trainer.distill.errors import DistillError
from trainer.distill.train import draw_probabilities
from trainer.distill_cli import main as distill_main

TASK = "fixed_password"  # 2 Hz queries, signal button_pressed, wrist camera
WRIST = "/cam_wrist/image/compressed"


@pytest.fixture(scope="session")
def built(tmp_path_factory: pytest.TempPathFactory, worker_id: str) -> Path:
    """Four tiny fixed_password demos (48 px) labeled by the stub from ground truth, and a
    detector distilled from them (via the CLI). Built once per test session: pytest-xdist
    workers share the folder under a file lock instead of each building their own."""
    base = tmp_path_factory.getbasetemp()
    root = (base if worker_id == "master" else base.parent) / "distill_sim_set"
    root.mkdir(exist_ok=True)
    with open(root / ".lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not (root / "done").exists():
            _build(root)
            (root / "done").write_text("ok")
    return root


def _build(root: Path) -> None:
    from sim.cli import main as sim_main

    d = root / "eps"
    assert sim_main(["record", TASK, str(d), "-n", "4", "--image-size", "48"]) == 0
    assert label_main([str(d), "--task", TASK, "-q", "--no-cache"]) == 0
    argv = [str(d), "--task", TASK, "--out", str(root / "det"), "--steps", "150"]
    argv += ["--image-size", "48", "--width", "8", "--batch-size", "16", "--threads", "1"]
    assert distill_main(argv) == 0


@pytest.fixture
def sim_set(built: Path) -> Path:
    return built / "eps"


@pytest.fixture
def detector(built: Path) -> Path:
    return built / "det"


@pytest.mark.slow
def test_distilled_detector_beats_chance_on_held_out_episodes(sim_set, detector) -> None:
    spec = json.loads((detector / CONFIG).read_text())
    held = spec["training"]["held_out_episodes"]
    assert len(held) == 1 and held[0] not in spec["training"]["train_episodes"]
    assert spec["training"]["held_out_score"]["recall"] > 0  # always-NO has recall 0
    # Balanced accuracy against the ground truth, through the online API.
    det = load_detector(detector)
    ep_path = sim_set / held[0]
    gt_t, gt_v, times = ground_truth_series(ep_path, get_task(TASK))
    truth = [gt_v[int(np.searchsorted(gt_t, t, side="right")) - 1] for t in times]
    preds, prev = [], None
    with open_episode(ep_path) as ep:
        for t in times:
            ft = ep.frame_time_at(WRIST, t)
            assert ft is not None
            cur = {WRIST: ep.frames(WRIST, [ft])[ft].rgb()}
            v = det.predict(cur, prev)
            assert 0.0 <= v.p_yes <= 1.0 and v.latency_s > 0
            preds.append(v.yes)
            prev = cur
    y, p = np.array(truth), np.array(preds)
    assert y.any() and (~y).any()
    balanced = 0.5 * (p[y].mean() + (~p[~y]).mean())
    assert balanced > 0.7, balanced


@pytest.mark.slow
def test_detector_backend_round_trips_through_cache_and_sidecars(
    sim_set, detector, tmp_path, capsys
) -> None:
    ep = sorted(sim_set.glob("*.mcap"))[0]
    cache = tmp_path / "cache.sqlite"
    common = [str(ep), "--task", TASK, "--vlm", "distilled", "--model", str(detector)]
    common += ["--cache", str(cache)]
    assert label_main([*common, "--out", str(tmp_path / "o1")]) == 0
    first = sc.load(sc.sidecar_path(ep, TASK, tmp_path / "o1", sim_set))
    assert first.detector.backend == "distilled" and first.complete
    sha = hashlib.sha256((detector / WEIGHTS).read_bytes()).hexdigest()
    assert dict(first.detector.params)["weights_sha256"] == sha
    assert {q.raw for q in first.queries} <= {"YES", "NO"}
    assert not any(q.cached for q in first.queries)
    capsys.readouterr()
    assert label_main([*common, "--out", str(tmp_path / "o2")]) == 0
    second = sc.load(sc.sidecar_path(ep, TASK, tmp_path / "o2", sim_set))
    assert all(q.cached for q in second.queries)
    assert [q.answer for q in second.queries] == [q.answer for q in first.queries]
    assert "0 new" in capsys.readouterr().out
    # The real sidecar (the stub's, next to the episode) is untouched.
    assert sc.load(sc.sidecar_path(ep, TASK)).detector.backend == "stub"


@pytest.mark.slow
def test_changed_weights_are_refused(detector, sim_set, tmp_path, capsys) -> None:
    bad = tmp_path / "det"
    shutil.copytree(detector, bad)
    data = bytearray((bad / WEIGHTS).read_bytes())
    data[-1] ^= 0xFF
    (bad / WEIGHTS).write_bytes(bytes(data))
    with pytest.raises(DistillError, match="sha256 does not match"):
        load_detector(bad)
    ep = str(sorted(sim_set.glob("*.mcap"))[0])
    assert label_main([ep, "--task", TASK, "--vlm", "distilled", "--model", str(bad)]) == 2
    assert "Re-run bpp-distill" in capsys.readouterr().err


@pytest.mark.slow
def test_online_api_matches_cameras_by_task_selector(detector) -> None:
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(2)  # as a policy in the same process might have it
    det = load_detector(detector)
    assert det.cameras == (WRIST,)
    img = np.full((48, 48, 3), 90, np.uint8)
    a = det.predict({"/robot/wrist_rgb": img}, {"/robot/wrist_rgb": img})
    b = det.predict({WRIST: img}, {WRIST: img})
    assert a.p_yes == pytest.approx(b.p_yes)
    c = det.predict({WRIST: img}, None, jpeg_quality=90)  # rendered frames, JPEG as recorded
    assert 0.0 <= c.p_yes <= 1.0 and c.yes == (c.p_yes >= det.spec.threshold)
    threads = torch.get_num_threads()
    torch.set_num_threads(before)
    assert threads == 2  # the detector runs on one thread and gives the setting back
    with pytest.raises(DistillError, match="needs cameras"):
        det.predict({"/cam_top/image/compressed": img})


def test_no_labels_is_an_error(tmp_path, make_episode, capsys) -> None:
    make_episode("ep", "mcap", folder=tmp_path)
    assert distill_main([str(tmp_path), "--task", TASK, "--out", str(tmp_path / "d")]) == 1
    assert "label them first" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


@settings(max_examples=50, deadline=None)
@given(
    st.lists(st.text("0123456789abcdef", min_size=8, max_size=8), unique=True, max_size=12),
    st.floats(0.05, 0.9),
    st.integers(0, 5),
)
def test_split_is_by_episode_and_never_empty(shas: list[str], frac: float, seed: int) -> None:
    held = split_episodes(shas, frac, seed)
    assert len(held) == len(shas)
    if len(shas) >= 2:
        assert any(held) and not all(held)
    else:
        assert not any(held)
    assert split_episodes(shas, frac, seed) == held


def test_batches_balance_classes_and_favour_reviewed_episodes() -> None:
    labels = np.array([1, 0, 0, 0, 0, 1], np.float32)
    weights = np.array([1, 1, 1, 3, 3, 3], np.float32)  # the last three are reviewed
    p = draw_probabilities(labels, weights)
    assert p.sum() == pytest.approx(1.0)
    assert p[labels > 0].sum() == pytest.approx(0.5)  # YES as likely as NO
    assert p[5] == pytest.approx(3 * p[0]) and p[3] == pytest.approx(3 * p[1])
    only_no = draw_probabilities(np.zeros(3, np.float32), np.array([1, 1, 2], np.float32))
    assert only_no == pytest.approx([0.25, 0.25, 0.5])


def test_distill_refuses_a_width_no_detector_may_have_before_reading(
    tmp_path, make_episode, capsys
) -> None:
    make_episode("ep", "mcap", folder=tmp_path)  # unlabeled: the width is refused first
    argv = [str(tmp_path), "--task", TASK, "--out", str(tmp_path / "d")]
    assert distill_main([*argv, "--width", "100000"]) == 1
    err = capsys.readouterr().err
    assert "--width is 100000" in err and "smaller --width" in err
    assert not (tmp_path / "d").exists()


def test_spec_fields_are_checked_one_by_one() -> None:
    from trainer.distill.artifact import DetectorSpec

    task = get_task(TASK)
    good = DetectorSpec(
        task=TASK,
        prompt_sha256=task.prompt_sha256,
        cameras=(WRIST,),
        selectors=task.cameras,
        use_previous=True,
        image_size=48,
        backbone="resnet10",
        width=8,
        rate_hz=2.0,
        weights_sha256="0" * 64,
    ).to_json()
    assert DetectorSpec.from_json(good, "d.json").threshold == 0.5
    for field, value in [
        ("threshold", float("nan")),
        ("threshold", 0.0),
        ("rate_hz", float("inf")),
        ("width", 513),
        ("cameras", [WRIST, WRIST]),
        ("backbone", "resnet1000"),
    ]:
        with pytest.raises(DistillError, match=rf"d.json: field '{field}' .*re-run bpp-distill"):
            DetectorSpec.from_json({**good, field: value}, "d.json")


@pytest.mark.parametrize(
    ("flags", "line"),
    [
        (["--steps", "0"], "--steps, --batch-size and --width must be positive"),
        (["--width", "0"], "--steps, --batch-size and --width must be positive"),
        (["--image-size", "8"], "--image-size must be between 16 and 512"),
        (
            ["--val-fraction", "1"],
            "--val-fraction must be in [0, 1) and --reviewed-weight positive",
        ),
        (
            ["--reviewed-weight", "0"],
            "--val-fraction must be in [0, 1) and --reviewed-weight positive",
        ),
    ],
)
def test_distill_refuses_settings_out_of_range_in_one_line(tmp_path, capsys, flags, line):
    """The ranges are `DistillConfig`'s, checked before any episode is read."""
    from trainer.distill_cli import main

    assert main([str(tmp_path), "--task", TASK, "--out", str(tmp_path / "d"), *flags]) == 2
    assert capsys.readouterr().err == f"bpp-distill: error: {line}\n"
