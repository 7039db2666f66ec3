"""Shifted evaluation on ingredient_insertion: the steps are the two insertions and the
button press. A held-out operator inserts the first k lemons (handover), the hand hovers
between insertions (freeze), and the state-reading expert finishes either. Physics only."""

from __future__ import annotations

import pytest

from data_schemas.tasks import get_task
from sim.env import make_env
from trainer.evaluation.probes import expert_config
from trainer.evaluation.rollout import RolloutConfig, run_episode
from trainer.evaluation.shifts import ShiftDriver, StateExpert, plan_shift

from .test_shifts import Recorder

SEEDS = range(100_000, 100_004)


@pytest.fixture(scope="module", params=["ingredient_insertion_easy", "ingredient_insertion"])
def env(request):
    e = make_env(request.param, render=False)
    yield e
    e.close()


def test_handover_inserts_k_lemons_then_the_policy_acts_only_after(env):
    task = get_task(env.spec.name)
    for seed in SEEDS:
        pol = Recorder(env, history=False)
        res = run_episode(env, pol, task, seed, RolloutConfig(), None, ShiftDriver("handover"))
        k = plan_shift("handover", seed).press
        assert res.handback_s is not None and pol.acted
        assert min(pol.acted) >= res.handback_s
        # The searcher put exactly k lemons in; the still policy added none, pressed nothing.
        ep = env.task_state
        assert (ep.inserted, ep.pressed_with) == (k, None), seed
        assert ep.grasper.held is None


@pytest.mark.parametrize("shift", ["none", "handover", "freeze"])
def test_the_privileged_expert_recovers_every_shift(env, shift):
    task = get_task(env.spec.name)
    for seed in SEEDS:
        res = run_episode(
            env, StateExpert(env, expert_config(env, 5)), task, seed, RolloutConfig(), None,
            ShiftDriver(shift),
        )  # fmt: skip
        assert res.success, (shift, seed)
        if shift == "freeze":
            assert res.scripted_steps >= round(plan_shift("freeze", seed).hold_s * 50)


def test_freeze_inserts_and_presses_nothing_while_scripted(env):
    task = get_task(env.spec.name)
    seed = 100_001  # odd: the hand drifts over the bowl
    drv = ShiftDriver("freeze")
    seen: list[tuple[int, bool]] = []
    scripted = drv.override

    def watched(env_, last_action):
        a = scripted(env_, last_action)
        if a is not None:
            ep = env_.task_state
            seen.append((ep.inserted, ep.pressed_with is not None or ep.released))
        return a

    drv.override = watched  # type: ignore[method-assign]
    res = run_episode(env, StateExpert(env, expert_config(env, 5)), task, seed,
                      RolloutConfig(), None, drv)  # fmt: skip
    assert drv.plan.drift and seen
    # The count stayed at the planned step and no release or press happened in the hold.
    assert set(seen) == {(drv.plan.press, False)}
    assert res.success
