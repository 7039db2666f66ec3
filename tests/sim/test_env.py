"""Scene load and step for every task; observation shapes, rates and determinism."""

from __future__ import annotations

import numpy as np
import pytest

import sim
from sim.env import CAMERA_TOPICS, UnknownTaskError


@pytest.mark.parametrize("task", sorted(sim.TASKS))
def test_scene_loads_and_steps(task: str) -> None:
    env = sim.make_env(task, seed=0, image_size=32)
    obs = env.reset()
    assert set(obs.images) == set(CAMERA_TOPICS.values())
    for img in obs.images.values():
        assert img.shape == (32, 32, 3) and img.dtype == np.uint8
        assert img.std() > 5  # lit and textured, not a blank frame
    assert obs.proprio.shape == (env.proprio_dim,) and obs.proprio.dtype == np.float32
    assert obs.task_vector.shape == (sim.TASKS[task].task_vector_dim,)
    assert obs.oracle.shape == (sim.TASKS[task].oracle_dim,)
    assert obs.oracle.sum() == (0.0 if task == "drawer_search" else 1.0)
    assert set(obs.signals) == {sim.TASKS[task].signal}
    target = obs.proprio[:4].astype(np.float64) + np.array([0.05, 0.05, -0.05, 0.0])
    for _ in range(50):
        obs = env.step(target)
    assert obs.t_ns == 50 * 20_000_000
    assert np.allclose(obs.proprio[:3], target[:3], atol=0.01)
    assert not env.done
    env.close()


def test_cameras_tick_at_15_hz_on_the_control_clock() -> None:
    env = sim.make_env("variable_password", seed=0, image_size=16)
    obs = env.reset()
    ticks = [obs.t_ns] if obs.new_frames else []
    a = obs.proprio[:4].astype(np.float64)
    for _ in range(100):  # 2 s
        obs = env.step(a)
        if obs.new_frames:
            ticks.append(obs.t_ns)
    assert len(ticks) == 31  # t = 0 and 30 ticks in (0, 2] s
    assert max(np.diff(ticks)) <= 80_000_000
    env.close()


def test_same_seed_and_actions_give_the_same_observations() -> None:
    runs = []
    for _ in range(2):
        env = sim.make_env("fixed_password", seed=3, image_size=24)
        obs = env.reset()
        policy = env.expert()
        seq = [obs]
        for _ in range(60):
            obs = env.step(policy(obs))
            seq.append(obs)
        runs.append(seq)
        env.close()
    for a, b in zip(*runs, strict=True):
        assert np.array_equal(a.proprio, b.proprio)
        for topic in a.images:
            assert np.array_equal(a.images[topic], b.images[topic])


def test_different_seeds_shuffle_the_keypad() -> None:
    labels = set()
    for seed in range(3):
        env = sim.make_env("fixed_password", seed=seed, image_size=16)
        env.reset()
        labels.add(tuple(env.task_state.labels))  # type: ignore[attr-defined]
        env.close()
    assert len(labels) == 3


def test_unknown_task_names_the_known_ones() -> None:
    with pytest.raises(UnknownTaskError, match="drawer_search"):
        sim.make_env("nope")


def test_list_tasks_names_the_papers_four_sim_tasks_the_control_and_the_variant() -> None:
    assert sim.list_tasks() == [
        "drawer_search",
        "fixed_password",
        "fixed_password_layout",  # the control with the layout as task vector
        "ingredient_insertion",
        "ingredient_insertion_easy",  # the variant with larger lemons and a wider grasp
        "variable_password",
    ]
