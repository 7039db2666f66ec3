"""Each scripted expert completes its task, with exactly one sampled rising edge per event;
the sim registry and the labeling task registry describe the same tasks."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

import sim
from data_schemas.errors import TaskError
from data_schemas.tasks import BUILTIN_TASKS
from labeler.guards import RATE_SLACK
from sim.env import CAMERA_HZ, CAMERA_TOPICS
from sim.tasks.base import labeling_task
from sim.tasks.password import hamming_score
from tests.sim.helpers import QUERY_HZ, raw_onsets, run_expert, sampled_onsets


def test_every_sim_task_is_the_labeling_task_of_its_name_and_they_agree() -> None:
    assert set(sim.TASKS) == {n for n, t in BUILTIN_TASKS.items() if t.sim}
    for name, spec in sim.TASKS.items():
        task = BUILTIN_TASKS[name]
        assert spec.task is task and spec.name == name and spec.signal == task.signal
        # bpp-label must be able to query the recorded episodes as the task says:
        # its camera selectors pick a recorded camera and its rate is one the cameras give.
        assert any(sel in topic for sel in task.cameras for topic in CAMERA_TOPICS.values())
        assert task.rate_hz <= CAMERA_HZ * RATE_SLACK
        # a naive history window longer than an episode could never be filled
        assert task.history_horizon_s < spec.horizon_s


def test_a_sim_task_without_a_labeling_task_is_refused_naming_the_fix() -> None:
    for name in ("no_such_task", "mug_replacement"):  # unknown; a real-world task
        with pytest.raises(TaskError, match=r"sim=True and a signal in data_schemas/tasks\.py"):
            labeling_task(name)


EXPECTED = {
    "fixed_password": 7,
    "variable_password": 4,
    "ingredient_insertion": 2,
    "ingredient_insertion_easy": 2,
}
#: Seeds whose expert misses a grasp and retries it.
WITH_A_MISS = {("ingredient_insertion", 2), ("drawer_search", 3)}
SEEDS = {
    "fixed_password": (0, 1),
    "variable_password": (0, 1, 2),
    "ingredient_insertion": (0, 1, 2),
    "drawer_search": (0, 2, 3),
}


def _check(task: str, seed: int) -> None:
    run = run_expert(task, seed)
    assert run.success, f"{task} seed {seed}: score {run.score}"
    signal = sim.TASKS[task].signal
    times = [o.t_ns for o in run.observations]
    values = [o.signals[signal] for o in run.observations]
    start = min(o.t_ns for o in run.observations if len(o.images) == 2)
    edges = sampled_onsets(times, values, start, QUERY_HZ[task])
    if task == "drawer_search":
        expected = int(run.observations[-1].oracle.sum())  # drawers opened
        assert expected >= 1
    else:
        expected = EXPECTED[task]
    assert raw_onsets(values) == expected
    assert len(edges) == expected, f"{task} seed {seed}: edges at {edges}"
    if (task, seed) in WITH_A_MISS:  # the first grasp missed, was retried, and still succeeded
        assert run.task_state.missed_grasps >= 1  # type: ignore[attr-defined]


@pytest.mark.parametrize("seed", SEEDS["fixed_password"])
def test_fixed_password_expert_enters_the_password_with_seven_presses(seed: int) -> None:
    _check("fixed_password", seed)


@pytest.mark.parametrize("seed", SEEDS["variable_password"])
def test_variable_password_expert_enters_its_password_with_four_presses(seed: int) -> None:
    _check("variable_password", seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS["ingredient_insertion"])
def test_ingredient_insertion_expert_drops_two_lemons_then_presses(seed: int) -> None:
    _check("ingredient_insertion", seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", (0, 2))
def test_the_easy_ingredient_variant_keeps_the_rules_and_the_expert_still_succeeds(
    seed: int,
) -> None:
    """ingredient_insertion_easy: the same 6-10 lemons from the same seed, longer and higher
    (never wider across the fingers), in a smaller spawn box, grasped within 3 cm; the
    expert's demo is still two lemons in and the button, one keyframe per lemon."""
    from sim.tasks.ingredient_insertion import EASY, LEMON_HALF

    plain = sim.TASKS["ingredient_insertion"].make(np.random.default_rng(seed))
    easy = sim.TASKS["ingredient_insertion_easy"].make(np.random.default_rng(seed))
    assert easy.n == plain.n and 6 <= easy.n <= 10
    assert EASY.lemon_half[0] == LEMON_HALF[0] and EASY.lemon_half[1] > LEMON_HALF[1]
    assert easy.grasper.tolerance == 0.03 > plain.grasper.tolerance
    assert np.all(np.abs(easy.xy[:, 0]) <= 0.3) and np.all(np.abs(easy.xy[:, 1]) <= 0.22)
    _check("ingredient_insertion_easy", seed)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SEEDS["drawer_search"])
def test_drawer_search_expert_finds_the_key_with_one_onset_per_opened_drawer(seed: int) -> None:
    _check("drawer_search", seed)


def test_drawer_search_expert_checks_each_drawer_once_and_the_key_drawer_last() -> None:
    run = run_expert("drawer_search", 5)
    task = run.task_state
    checked = run.observations[-1].oracle
    assert checked[task.key_drawer] == 1.0  # type: ignore[attr-defined]
    # The oracle only ever grows, one drawer at a time.
    counts = [int(o.oracle.sum()) for o in run.observations]
    assert all(b - a in (0, 1) for a, b in itertools.pairwise(counts))


def test_variable_password_task_vector_is_the_one_hot_password() -> None:
    env = sim.make_env("variable_password", seed=4, image_size=16)
    obs = env.reset()
    password = env.task_state.target  # type: ignore[attr-defined]
    grid = obs.task_vector.reshape(4, 3)
    assert grid.sum(axis=1).tolist() == [1.0] * 4
    assert "".join(str(int(np.argmax(r)) + 1) for r in grid) == password
    assert len(set(password)) < 4
    env.close()


def test_password_score_is_one_minus_normalized_hamming_distance() -> None:
    assert hamming_score(list("1112134"), "1112134") == 1.0
    assert hamming_score(list("1112131"), "1112134") == 6 / 7
    assert hamming_score(list("21"), "1213") == 0.0  # missing presses count as wrong
    assert hamming_score(list("1223"), "1213") == 0.75


@pytest.mark.slow
@pytest.mark.parametrize("task", ["ingredient_insertion", "ingredient_insertion_easy"])
def test_the_lemon_expert_takes_the_lemon_nearest_its_hand_each_time(task: str) -> None:
    """The demonstrator's rule: each lemon it goes for is the one nearest the hand when it
    sets off (so which lemon comes next follows from the scene, and a policy need not
    average over 6-10 equally likely ones); the first is the one nearest the start."""
    import sim.robot as robot

    for seed in (1, 4):
        env = sim.make_env(task, seed=seed, image_size=16, render=False)
        obs = env.reset()
        ep = env.task_state
        nearest_home = ep.nearest_lemons(env.data, robot.HOME[:2])  # type: ignore[attr-defined]
        order: list[int] = []
        policy = env.expert("steady")
        while not env.done:
            order += [i for i, b in enumerate(ep.in_bowl) if b and i not in order]  # type: ignore[attr-defined]
            obs = env.step(policy(obs))
        env.close()
        assert env.success and order[0] == nearest_home[0], (seed, order, nearest_home)
        assert len(order) == 2


def test_ingredient_insertion_lemon_touching_the_bowl_vanishes() -> None:
    run = run_expert("ingredient_insertion", 1)
    task = run.task_state
    assert sum(task.in_bowl) == 2  # type: ignore[attr-defined]
    assert run.observations[-1].oracle.tolist() == [0.0, 0.0, 1.0]


def test_the_layout_control_is_fixed_password_with_the_layout_as_task_vector() -> None:
    """Same seed, same episode (labels, password, expert presses); only the task vector
    differs, and it says where each of digits 1-4 sits."""
    plain = sim.TASKS["fixed_password"].make(np.random.default_rng(3))
    control = sim.TASKS["fixed_password_layout"].make(np.random.default_rng(3))
    assert control.labels == plain.labels and control.target == plain.target
    assert plain.task_vector.size == 0
    rows = control.task_vector.reshape(4, 9)
    assert rows.sum(axis=1).tolist() == [1.0] * 4
    assert [control.labels[int(np.argmax(r))] for r in rows] == list("1234")
