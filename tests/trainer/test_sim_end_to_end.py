"""A real recorded sim episode: label from ground truth, train bpp and oracle, act in the env."""

from __future__ import annotations

import numpy as np
import pytest

from tests.trainer.factory import TINY, write_sidecar

pytestmark = pytest.mark.slow


def _rising_edges_s(ep_path, signal: str, rate_hz: float) -> tuple[float, ...]:
    from data_schemas.readers import open_episode

    with open_episode(ep_path) as ep:
        gt = ep.ground_truth()
    times = np.asarray([t for t, _ in gt])
    on = np.asarray([bool(r["signals"][signal]) for _, r in gt])
    out, prev = [], False
    for k in range(int(times[-1] * rate_hz // 1e9) + 1):
        i = int(np.searchsorted(times, round(k * 1e9 / rate_hz), side="right")) - 1
        if on[i] and not prev:
            out.append(k / rate_hz)
        prev = bool(on[i])
    return tuple(out)


def test_train_on_a_recorded_sim_episode_and_act_in_the_env(tmp_path, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "egl")
    import trainer
    from sim.env import make_env
    from sim.record import record_episode
    from trainer.cli import main
    from trainer.policy.observation import Observation

    res = record_episode("fixed_password", 0, tmp_path / "eps", image_size=32)
    assert res.path is not None
    kfs = _rising_edges_s(res.path, "button_pressed", 2.0)
    assert kfs  # the expert presses buttons
    write_sidecar(res.path, "fixed_password", kfs)
    for method in ("bpp", "oracle"):
        out = tmp_path / method
        assert (
            main(
                [
                    str(tmp_path / "eps"),
                    "--task",
                    "fixed_password",
                    "--method",
                    method,
                    "--out",
                    str(out),
                    *TINY,
                    "--steps",
                    "4",
                    "--latency",
                    "3",
                ]
            )
            == 0
        )
    env = make_env("fixed_password", seed=1, image_size=32)
    try:
        obs = env.reset(seed=1)
        for method in ("bpp", "oracle"):
            pol = trainer.load_policy(tmp_path / method)
            assert set(pol.config.cameras) <= set(obs.images)
            assert pol.config.proprio_dim == obs.proprio.shape[0]
            a = pol.act(
                Observation(
                    obs.images,
                    obs.proprio,
                    obs.task_vector,
                    [obs.images],
                    oracle=obs.oracle if method == "oracle" else None,
                )
            )
            assert a.shape == (8, pol.config.action_dim) and np.isfinite(a).all()
            env.step(a[0])
    finally:
        env.close()
