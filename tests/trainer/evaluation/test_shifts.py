"""Shifted evaluation (trainer/evaluation/shifts.py): per-seed plans, the scripted prefix and
hand-back, the freeze, and the privileged expert that shows each shift is recoverable.
Physics only."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import pytest

from data_schemas.tasks import get_task
from sim.env import make_env
from sim.tasks import TASKS
from trainer.evaluation.probes import expert_config
from trainer.evaluation.rollout import RolloutConfig, run_episode
from trainer.evaluation.shifts import ShiftDriver, ShiftError, StateExpert, check_task, plan_shift
from trainer.policy.observation import Observation

TASK = "variable_password"
SEEDS = range(100_000, 100_004)


class Recorder:
    """A stand-in policy that holds the hand still and records when it is asked to act
    and which frames it observed (as a history policy would)."""

    def __init__(self, env, history: bool) -> None:
        cfg = expert_config(env, 10)
        self.config = cfg.__class__(**{**cfg.__dict__, "history_len": 3 if history else 0})
        self.env = env
        self.acted: list[float] = []
        self.observed: list[float] = []

    def reset(self, seed: int = 0) -> None:
        self.acted, self.observed = [], []

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None:
        self.observed.append(t_s)

    def act(self, obs: Observation) -> np.ndarray:
        assert obs.t_s is not None
        self.acted.append(obs.t_s)
        return np.repeat(np.asarray(self.env.data.ctrl, np.float32)[None], 10, 0)


@pytest.fixture(scope="module")
def env():
    e = make_env(TASK, render=False)
    yield e
    e.close()


def test_plans_are_a_pure_function_of_the_seed():
    for name in ("handover", "freeze"):
        plans = [plan_shift(name, s) for s in range(200)]
        assert plans == [plan_shift(name, s) for s in range(200)]
        assert {p.press for p in plans} == {1, 2}
    freezes = [plan_shift("freeze", s) for s in range(200)]
    assert all(2.0 <= p.hold_s <= 4.0 for p in freezes)
    assert [p.drift for p in freezes] == [s % 2 == 1 for s in range(200)]
    assert plan_shift("none", 3).press == 0


def test_handover_scripts_k_presses_then_the_policy_acts_only_after(env):
    task = get_task(TASK)
    for seed in SEEDS:
        pol = Recorder(env, history=True)
        res = run_episode(env, pol, task, seed, RolloutConfig(), None, ShiftDriver("handover"))
        k = plan_shift("handover", seed).press
        assert res.handback_s is not None and res.first_act_s is not None
        assert pol.acted and min(pol.acted) >= res.handback_s == res.first_act_s
        assert res.scripted_steps == round(res.handback_s * 50)
        # The searcher made exactly k presses, all correct; the still policy made none.
        assert env.task_state.counter.pressed == list(env.task_state.target[:k])


def test_a_history_policy_observes_the_prefix_it_did_not_drive():
    task = get_task(TASK)
    env = make_env(TASK, image_size=16)
    try:
        pol = Recorder(env, history=True)
        res = run_episode(env, pol, task, 100_000, RolloutConfig(), None, ShiftDriver("handover"))
    finally:
        env.close()
    assert res.handback_s is not None
    before = [t for t in pol.observed if t < res.handback_s]
    # Every camera tick of the prefix (15 Hz) reached the policy's window.
    assert len(before) >= int(res.handback_s * 15) - 1


def test_freeze_holds_without_pressing_and_hands_back(env):
    task = get_task(TASK)
    for seed in SEEDS:
        plan = plan_shift("freeze", seed)
        res = run_episode(
            env, StateExpert(env, expert_config(env, 5)), task, seed, RolloutConfig(), None,
            ShiftDriver("freeze"),
        )  # fmt: skip
        assert res.success, seed  # the expert with privileged state recovers
        assert res.scripted_steps >= round(plan.hold_s * 50)
        assert env.task_state.counter.pressed == list(env.task_state.target)


def test_freeze_presses_nothing_while_scripted(env):
    task = get_task(TASK)
    seed = 100_001  # odd: the freeze drifts over a wrong button
    drv = ShiftDriver("freeze")
    presses: list[int] = []
    scripted = drv.override

    def watched(env_, last_action):
        a = scripted(env_, last_action)
        if a is not None:
            presses.append(len(env_.task_state.counter.pressed))
        return a

    drv.override = watched  # type: ignore[method-assign]
    res = run_episode(env, StateExpert(env, expert_config(env, 5)), task, seed,
                      RolloutConfig(), None, drv)  # fmt: skip
    assert drv.plan.drift and presses
    assert set(presses) == {drv.plan.press}  # no press began during the scripted hold
    assert res.success


@pytest.mark.parametrize("shift", ["none", "handover", "freeze"])
def test_the_privileged_expert_recovers_every_shift(env, shift):
    task = get_task(TASK)
    for seed in SEEDS:
        res = run_episode(
            env, StateExpert(env, expert_config(env, 5)), task, seed, RolloutConfig(), None,
            ShiftDriver(shift),
        )  # fmt: skip
        assert res.success, (shift, seed)


def test_shifts_apply_to_the_tasks_made_of_steps_only():
    check_task("handover", TASKS["fixed_password"])
    check_task("freeze", TASKS["ingredient_insertion_easy"])
    check_task("none", TASKS["drawer_search"])
    with pytest.raises(ShiftError, match=r"password and ingredient tasks only.*drawer_search"):
        check_task("freeze", TASKS["drawer_search"])
