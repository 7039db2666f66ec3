"""The sim env a run is evaluated in (trainer/evaluation/evaluate.py `run_env`): the scene and the
time limit its demos were recorded with."""

from __future__ import annotations

import json
from pathlib import Path

import sim
from sim.env import get_spec, recording_horizon_s
from sim.record import record_episode
from trainer.evaluation.evaluate import run_env


def test_a_dwell_run_is_evaluated_in_its_recordings_longer_horizon(tmp_path: Path) -> None:
    task = "variable_password"
    horizon = recording_horizon_s(task, ["dwell"])
    env = sim.make_env(task, image_size=16, horizon_s=horizon)
    res = record_episode(task, 0, tmp_path, image_size=16, env=env, style="dwell")
    env.close()
    assert res.path is not None
    (tmp_path / "config.json").write_text(json.dumps({"episodes": [str(res.path)]}))
    env = run_env(tmp_path, task, 32)
    assert env.horizon_s == horizon > get_spec(task).horizon_s and env.image_size == 16
    env.close()
    (tmp_path / "config.json").write_text(json.dumps({"episodes": []}))
    assert run_env(tmp_path, task, 32).horizon_s == get_spec(task).horizon_s
