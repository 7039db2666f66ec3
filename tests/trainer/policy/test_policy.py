"""load_policy(run_dir).act(Observation) from a trained run: shapes, history buffer, input
checks."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import fields, replace

import numpy as np
import pytest

from tests.trainer.factory import TINY
from trainer.cli import main
from trainer.data.dataset import InputSizes
from trainer.policy.observation import Observation


@pytest.fixture(scope="module")
def runs(dataset_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("policy_runs")
    out = {}
    for name in ("bpp", "naive", "oracle", "naive_mask"):
        method = name.split("_")[0]
        extra = ["--history-pad", "mask"] if name == "naive_mask" else []
        out[name] = root / name
        assert (
            main(
                [
                    str(dataset_dir),
                    "--task",
                    "fixed_password",
                    "--method",
                    method,
                    "--out",
                    str(out[name]),
                    *TINY,
                    "--steps",
                    "3",
                    *extra,
                ]
            )
            == 0
        )
    return out


def _imgs(cams, value=0):
    return {c: np.full((48, 64, 3), value, np.uint8) for c in cams}


def test_import_trainer_does_not_import_torch():
    code = "import sys, trainer; assert 'torch' not in sys.modules; print(trainer.__all__)"
    assert (
        "load_policy"
        in subprocess.run(
            [sys.executable, "-c", code], check=True, capture_output=True, text=True
        ).stdout
    )


def test_bpp_policy_acts_with_any_number_of_keyframes(runs):
    import trainer

    p = trainer.load_policy(runs["bpp"])
    c = p.config
    assert (c.method, c.chunk, c.action_dim, c.proprio_dim, c.task_dim) == ("bpp", 8, 3, 3, 2)
    assert c.max_keyframes == 3 and c.control_rate_hz == pytest.approx(50.0)
    sizes = [f.name for f in fields(InputSizes)]
    assert [getattr(c, k) for k in sizes] == [getattr(p.stats, k) for k in sizes]
    p.reset()
    for n_kf in (0, 1, 5):  # more than the trained maximum: the first ones are used
        kfs = [_imgs(c.cameras, 9)] * n_kf
        a = p.act(Observation(_imgs(c.cameras), [0.1, 0.2, 0.3], [1.0, 0.0], kfs))
        assert a.shape == (8, 3) and a.dtype == np.float32 and np.isfinite(a).all()
    p.reset(seed=1)
    a1 = p.act(Observation(_imgs(c.cameras), [0, 0, 0], [1, 0]))
    p.reset(seed=1)
    assert np.array_equal(a1, p.act(Observation(_imgs(c.cameras), [0, 0, 0], [1, 0])))


def test_naive_policy_buffers_history_and_oracle_needs_its_vector(runs):
    import trainer
    from trainer.policy.loaded import PolicyInputError

    p = trainer.load_policy(runs["naive"])
    assert p.config.history_len == 3  # the 3 s episodes at a 1 s stride
    for i in range(6):
        p.observe(_imgs(p.config.cameras, i), t_s=i * 0.5)
    a = p.act(Observation(_imgs(p.config.cameras), [0, 0, 0], [1, 0], t_s=3.0))
    assert a.shape == (8, 3)
    assert len(p._buffer) == 7
    with pytest.raises(PolicyInputError, match="backwards"):
        p.act(Observation(_imgs(p.config.cameras), [0, 0, 0], [1, 0], t_s=1.0))
    o = trainer.load_policy(runs["oracle"])
    obs = Observation(_imgs(o.config.cameras), [0, 0, 0], [1, 0])
    with pytest.raises(PolicyInputError, match="oracle"):
        o.act(obs)
    assert o.act(replace(obs, oracle=[0, 1, 0])).shape == (8, 3)
    with pytest.raises(PolicyInputError, match="missing camera"):
        o.act(replace(obs, images={}, oracle=[0, 1, 0]))


def test_naive_window_hands_the_policy_no_clock(runs):
    """The same frames at two elapsed times: with replicate padding (the default) the
    policy's inputs, and so its chunk under the same noise, are identical; the mask ablation
    tells the two apart through its validity vector, which is the elapsed time."""
    import trainer

    for name, same in (("naive", True), ("naive_mask", False)):
        p = trainer.load_policy(runs[name])
        chunks = []
        for t_act in (1.0, 3.0):  # a 3 s window: two slots before the start, then none
            p.reset(seed=4)
            for i in range(int(t_act / 0.5)):
                p.observe(_imgs(p.config.cameras, 7), t_s=i * 0.5)
            chunks.append(
                p.act(Observation(_imgs(p.config.cameras, 7), [0, 0, 0], [1, 0], t_s=t_act))
            )
        assert np.array_equal(chunks[0], chunks[1]) == same, name
