"""benchmarks/layout_feature_probe.py: the probe reads a layout that is in its features, not
one that is not, and runs end to end on a tiny fixed_password run."""

from __future__ import annotations

import os

import numpy as np
import pytest

from tests.support.benchmarks import load_benchmark


def _layouts(rng: np.random.Generator, n: int) -> np.ndarray:
    """`(n, 4)` slots of digits 1-4 of `n` random keypads."""
    return np.stack([np.argsort(rng.permutation(9))[:4] for _ in range(n)])


def test_the_probe_reads_a_layout_in_its_features_and_not_noise() -> None:
    probe = load_benchmark("layout_feature_probe")
    rng = np.random.default_rng(0)
    y_fit, y_test = _layouts(rng, 200), _layouts(rng, 100)
    onehot = lambda y: np.eye(9)[y].reshape(len(y), -1)  # noqa: E731
    acc, every = probe.probe_scores(onehot(y_fit), y_fit, onehot(y_test), y_test)
    assert acc == 1.0 and every == 1.0
    noise = lambda n: rng.normal(size=(n, 36))  # noqa: E731
    acc, every = probe.probe_scores(noise(200), y_fit, noise(100), y_test)
    assert acc < 0.3 and every < 0.05  # chance: 1/9 a digit


@pytest.mark.slow
def test_the_probe_runs_on_a_tiny_fixed_password_run(tmp_path) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from sim.record import record_episode
    from tests.trainer.factory import TINY
    from trainer.cli import main as train

    eps = tmp_path / "eps"
    res = record_episode(
        "fixed_password", 0, eps, image_size=32, appearance="colour_caps,keypad_camera"
    )
    assert res.path is not None
    run = tmp_path / "oracle"
    args = [str(eps), "--task", "fixed_password", "--method", "oracle", "--out", str(run)]
    assert train([*args, *TINY, "--steps", "1"]) == 0
    probe = load_benchmark("layout_feature_probe")
    from trainer.policy.loaded import load_policy

    frames, slots = probe.first_frames(run, load_policy(run), range(3))
    assert len(frames) == 3 and slots.shape == (3, 4)
    assert set(frames[0]) == {f"/cam_{c}/image/compressed" for c in ("top", "wrist", "keypad")}
    assert all(len(set(s)) == 4 for s in slots)  # four digits, four different slots
    rows = probe.report([run], fit=12, test=6)
    encoders = {r[1] for r in rows}
    cameras = {r[2] for r in rows}
    assert encoders == {"trained", "fresh (seed 0)", "pixels"}
    assert cameras == {"cam_top", "cam_wrist", "cam_keypad", "all"}
    assert len(rows) == 12 and all(0 <= r[3] <= 1 and 0 <= r[4] <= 1 for r in rows)
