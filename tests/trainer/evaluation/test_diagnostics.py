"""Diagnostics that localize a policy failure, at tiny sizes (trainer/evaluation/probes.py,
trainer/train/validation.py): the expert through the policy interface, overfitting one demo,
the handover probe and the held-out chunk error in metrics.jsonl."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from data_schemas.tasks import get_task
from tests.trainer.factory import TINY, make_dataset_dir
from trainer.cli import main as train_main

os.environ.setdefault("MUJOCO_GL", "egl")
VP = get_task("variable_password")
DEMO_SEED = 7
#: Tiny model that memorizes one demo in ~1000 steps at lr 1e-3 (measured: loss 0.007).
OVERFIT = [
    "--image-size", "32", "--encoder-width", "8", "--d-model", "64", "--layers", "2",
    "--heads", "4", "--threads", "1", "--warmup-steps", "50", "--lr", "1e-3",
]  # fmt: skip


@pytest.fixture(scope="module")
def env():
    from sim.env import make_env

    e = make_env("variable_password", image_size=32)
    yield e
    e.close()


def test_the_expert_through_the_rollout_and_policy_interface_succeeds(env):
    """(a) The scripted expert as a chunking policy, executed by run_episode exactly like a
    trained policy, reaches its own success rate: env, action and timing path are sound."""
    from trainer.evaluation.probes import ExpertPolicy
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    for seed in (100_000, 100_001):
        res = run_episode(env, ExpertPolicy(env, 20), VP, seed, RolloutConfig(20), None)
        assert res.success and res.score == 1.0 and res.policy_calls > 10
        # The password entered ends the episode; the oracle's last class is "all pressed".
        assert res.task_ended and res.final_oracle[-1] == 1.0 and sum(res.final_oracle) == 1


def test_an_episode_cut_short_says_it_ran_out_and_where_it_stopped(env):
    """A failed rollout records that the task did not end it and the press count it
    reached, so an evaluation tells "never finished" from "finished wrong"."""
    from trainer.evaluation.probes import ExpertPolicy
    from trainer.evaluation.rollout import RolloutConfig, run_episode

    res = run_episode(env, ExpertPolicy(env, 20), VP, 100_000, RolloutConfig(20, 40), None)
    doc = res.to_json()
    assert doc["task_ended"] is False and doc["steps"] == 40
    assert doc["final_oracle"][0] == 1.0 and sum(doc["final_oracle"]) == 1  # no press yet


def test_shifted_password_asks_for_another_button_at_every_position():
    from sim.tasks.variable_password import password_vector
    from trainer.evaluation.probes import shifted_password

    v = shifted_password(password_vector("1123"))
    assert np.array_equal(v, password_vector("2231"))


@pytest.fixture(scope="module")
def overfit_run(tmp_path_factory):
    """One recorded demo and an oracle policy trained on it to near-zero loss."""
    from sim.record import record_episode

    root = tmp_path_factory.mktemp("overfit")
    assert record_episode(VP.name, DEMO_SEED, root / "demo", image_size=32).path is not None
    run = root / "run"
    args = [str(root / "demo"), "--task", VP.name, "--method", "oracle", "--out", str(run)]
    assert train_main([*args, "--steps", "1000", *OVERFIT]) == 0
    return run


@pytest.mark.slow
def test_one_demo_trained_to_near_zero_loss_replays_to_success(overfit_run, env):
    """(d) Overfitting one demo proves the training path can learn a closed-loop skill:
    from the demo's own seed the policy enters the whole password."""
    from trainer.evaluation.rollout import RolloutConfig, run_episode
    from trainer.policy.loaded import load_policy

    rows = [json.loads(x) for x in (overfit_run / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["loss"] < 0.02
    pol = load_policy(overfit_run)
    res = run_episode(env, pol, VP, DEMO_SEED, RolloutConfig(), None)
    assert res.success, f"score {res.score}"


@pytest.mark.slow
def test_handover_probe_on_the_memorized_seed(overfit_run, env):
    """(b) Handed over after each press of its own demo, the policy presses the next digit;
    its chunk moves when the oracle's count or the task vector changes."""
    from trainer.evaluation.probes import probe_handover, summarize_handover
    from trainer.policy.loaded import load_policy

    pol = load_policy(overfit_run)
    recs = probe_handover(env, pol, VP, [DEMO_SEED], None, 20)
    assert [r.k for r in recs] == [0, 1, 2, 3]
    summ = summarize_handover(recs)
    assert summ.next_press_correct >= 0.75
    assert set(summ.moves) == {"task_vector", "oracle"}
    assert summ.moves["oracle"] > 0.05


def test_held_out_chunk_error_is_logged_at_each_checkpoint(tmp_path):
    """(c) With --val-fraction the run holds episodes out and logs the sampled chunk's
    error on them; the training rows keep their shape (loss.png still plots)."""
    data = make_dataset_dir(tmp_path, n=4)
    run = tmp_path / "run"
    args = [str(data), "--task", "fixed_password", "--method", "bpp", "--out", str(run)]
    assert (
        train_main([*args, "--steps", "4", "--ckpt-every", "2", "--val-fraction", "0.25", *TINY])
        == 0
    )
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in rows if r.get("kind") == "val"]
    assert [r["step"] for r in val] == [2, 4]
    assert all(np.isfinite(r["val_chunk_mae"]) and r["val_chunk_mae"] > 0 for r in val)
    cfg = json.loads((run / "config.json").read_text())
    assert len(cfg["episodes"]) == 3  # one of four held out
    assert (run / "loss.png").exists()


def test_heldout_indices_spread_and_always_leave_training_data():
    from trainer.train.loop import heldout_indices

    assert heldout_indices(20, 0.05) == [0]
    assert heldout_indices(20, 0.2) == [0, 6, 13, 19]
    assert heldout_indices(1, 0.5) == [] and heldout_indices(2, 0.9) == [0]
    assert heldout_indices(10, 0.0) == []


def test_old_runs_load_with_the_objective_they_were_trained_with(tmp_path: Path):
    """A config saved before prediction/global_cond existed keeps its epsilon objective."""
    from trainer.core.config import TrainConfig

    old = TrainConfig().to_json()
    for k in ("prediction", "global_cond", "history_window", "history_pad"):
        old.pop(k)
    cfg = TrainConfig.from_json(old, "config")
    assert (cfg.prediction, cfg.global_cond, cfg.history_window) == ("epsilon", False, "paper")
    assert cfg.history_pad == "mask"  # naive runs saved before it kept their validity vector
    new = TrainConfig.from_json(TrainConfig().to_json(), "config")
    assert (new.prediction, new.global_cond, new.history_window) == ("sample", True, "data")
