"""Operator styles (sim/styles.py) and the scripted helpers of the shifted evaluation.

Physics only wherever no file is needed: an episode then takes a fraction of a second.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Iterable
from pathlib import Path

import numpy as np
import pytest

import sim
import sim.tasks.buttons as buttons
from data_schemas.readers import open_episode
from sim.cli import _parser
from sim.env import get_spec, recording_horizon_s
from sim.record import record_episode
from sim.styles import (
    HELD_OUT,
    STYLES,
    TRAINING_MIX,
    UnknownStyleError,
    chance,
    draw,
    parse_styles,
    style_for_seed,
)
from sim.tasks.password import PasswordEpisode, freeze_script, press_script
from sim.timing import press_intervals, sampled_onsets
from tests.sim.helpers import QUERY_HZ, run_expert

#: sha256 (first 16 hex digits) of the float64 actions of the original, pre-style expert,
#: taken from the unmodified code: `original` must reproduce them bit for bit (and `steady`,
#: which differs only in its press holds, does on the tasks without buttons). The lemon
#: expert's digest is of its nearest-lemon-first rule, which replaced a random pick.
ORIGINAL = {
    ("variable_password", 0): "45ab9a8bfef913d9",
    ("variable_password", 1): "63cbda207d549719",
    ("fixed_password", 0): "4d94b484950cde61",
    ("drawer_search", 1): "9e0ffea6880690dd",
    ("ingredient_insertion", 0): "79e6c74fe72d6ae3",
}
PASSWORD_TASKS = ("variable_password", "fixed_password")
#: Every style but original (kept as it was) holds each press at least this long, s.
MIN_HOLD_S = 1.0
STEP_S = 0.02


def digest(actions: list[np.ndarray] | np.ndarray) -> str:
    a = np.ascontiguousarray(np.asarray(actions, np.float64))
    return hashlib.sha256(a.tobytes()).hexdigest()[:16]


def down_signal(task: str, seed: int, style: str) -> tuple[np.ndarray, bool]:
    run = run_expert(task, seed, style=style, render=False)
    signal = sim.TASKS[task].signal
    return np.array([o.signals[signal] for o in run.observations]), run.success


@pytest.mark.parametrize(
    ("task", "seed"),
    [
        pytest.param(t, s, marks=[pytest.mark.slow] if "password" not in t else [])
        for t, s in sorted(ORIGINAL)
    ],
)
def test_original_reproduces_the_original_experts_actions_bit_for_bit(task: str, seed: int) -> None:
    run = run_expert(task, seed, style="original", render=False)
    assert run.success
    assert digest(run.actions) == ORIGINAL[task, seed]
    if "password" not in task:
        steady = run_expert(task, seed, style="steady", render=False)
        assert digest(steady.actions) == ORIGINAL[task, seed]


def test_steady_differs_from_the_original_only_in_longer_holds() -> None:
    down_o, _ = down_signal("variable_password", 0, "original")
    down_s, ok = down_signal("variable_password", 0, "steady")
    assert ok
    orig, steady = press_intervals(down_o), press_intervals(down_s)
    assert len(orig) == len(steady)
    assert min(b - a for a, b in orig) * STEP_S < MIN_HOLD_S  # why steady exists
    assert all((sb - sa) >= (ob - oa) for (oa, ob), (sa, sb) in zip(orig, steady, strict=True))


def test_the_default_style_is_steady() -> None:
    run = run_expert("variable_password", 0, render=False)
    assert digest(run.actions) == digest(
        run_expert("variable_password", 0, style="steady", render=False).actions
    )


def test_recording_with_original_writes_the_original_actions_and_the_style(
    tmp_path: Path,
) -> None:
    res = record_episode("variable_password", 1, tmp_path, image_size=16, style="original")
    assert res.path is not None and res.style == "original"
    with open_episode(res.path) as ep:
        actions = [np.asarray(m.position, np.float64) for _, m in ep.reader.iter_topic("/action")]
        assert ep.metadata("bpp.episode")["style"] == "original"
    assert digest(actions) == ORIGINAL["variable_password", 1]


@pytest.mark.parametrize("style", sorted(STYLES))
def test_same_seed_and_style_give_identical_actions(style: str) -> None:
    a = run_expert("variable_password", 3, style=style, render=False).actions
    b = run_expert("variable_password", 3, style=style, render=False).actions
    assert digest(a) == digest(b)


def test_styles_behave_differently_on_the_same_seed() -> None:
    digests = {
        s: digest(run_expert("variable_password", 3, style=s, render=False).actions) for s in STYLES
    }
    assert len(set(digests.values())) == len(STYLES)


def test_held_out_style_is_never_in_the_default_mix() -> None:
    assert set(HELD_OUT).isdisjoint(TRAINING_MIX)
    assert set(TRAINING_MIX) | set(HELD_OUT) <= set(STYLES)
    assert "searcher" in HELD_OUT and "steady" in TRAINING_MIX
    args = _parser().parse_args(["record", "variable_password", "out"])
    assert parse_styles(args.styles) == TRAINING_MIX


def test_parse_styles_refuses_unknown_names_in_one_line_listing_the_known_ones() -> None:
    assert parse_styles(" quick, searcher ,quick") == ("quick", "searcher", "quick")
    for text in ("steady,nope", "", " , "):
        with pytest.raises(UnknownStyleError) as e:
            parse_styles(text)
        msg = str(e.value)
        assert "\n" not in msg and all(name in msg for name in STYLES)
    with pytest.raises(UnknownStyleError, match="'nope'"):
        parse_styles("nope")


def test_style_for_seed_goes_round_robin() -> None:
    mix = ("steady", "quick", "deliberate")
    assert [style_for_seed(mix, i) for i in range(5)] == [*mix, "steady", "quick"]
    with pytest.raises(ValueError):
        style_for_seed((), 0)


def test_unused_style_features_draw_no_random_numbers() -> None:
    rng, ref = np.random.default_rng(5), np.random.default_rng(5)
    assert chance(rng, 0.0) is False and chance(rng, 1.0) is True
    assert draw(rng, (0.3, 0.3)) == 0.3
    assert rng.random() == ref.random()  # nothing was drawn above


def test_env_expert_refuses_an_unknown_style() -> None:
    env = sim.make_env("variable_password", render=False)
    env.reset(seed=0)
    with pytest.raises(UnknownStyleError, match="known: steady"):
        env.expert("sloppy")


@pytest.mark.parametrize("style", sorted(STYLES))
@pytest.mark.parametrize("task", PASSWORD_TASKS)
def test_every_style_enters_the_password_in_time_seen_once_per_press(task: str, style: str) -> None:
    """Success within the horizon; each press one rising edge at the 2 Hz query rate for
    every sampling phase; presses held >= 1 s except original's (0.88 s and up, as it was)."""
    n = len(sim.TASKS[task].make(np.random.default_rng(0)).target)  # type: ignore[attr-defined]
    stride = round(1 / (QUERY_HZ[task] * STEP_S))
    holds = []
    for seed in (0, 1) if task == "variable_password" else (0,):
        down, success = down_signal(task, seed, style)
        assert success, f"{style} seed {seed}"
        presses = press_intervals(down)
        assert len(presses) == n
        assert all(sampled_onsets(down, stride, p) == n for p in range(stride))
        holds += [(off - on) * STEP_S for on, off in presses]
    if style == "original":
        assert min(holds) >= 0.8
    else:
        assert min(holds) >= MIN_HOLD_S, f"{style}: shortest press {min(holds):.2f} s"


@pytest.mark.slow
@pytest.mark.parametrize("style", sorted(set(STYLES) - {"steady", "original"}))
@pytest.mark.parametrize("task", ["drawer_search", "ingredient_insertion"])
def test_every_style_solves_the_manipulation_tasks_seen_once_per_event(
    task: str, style: str
) -> None:
    down, success = down_signal(task, 2, style)
    assert success
    events = len(press_intervals(down))
    assert events >= (1 if task == "drawer_search" else 2)
    assert sampled_onsets(down, round(1 / (QUERY_HZ[task] * STEP_S)), 0) == events


def _run_script(env: sim.SimEnv, script: Iterable[np.ndarray]) -> list[np.ndarray]:
    actions = []
    for a in script:
        actions.append(a)
        env.step(a)
    return actions


def test_press_script_presses_its_share_then_hands_back() -> None:
    env = sim.make_env("variable_password", render=False)
    env.reset(seed=4)
    task = env.task_state
    assert isinstance(task, PasswordEpisode)
    rng = np.random.default_rng(0)
    _run_script(env, press_script(task, env.data, rng, "searcher", 0, 2))
    assert task.counter.pressed == list(task.target[:2]) and not task.counter.is_down
    assert not env.done
    # The hand stays put once the script is over: no press happens on its own.
    for _ in range(50):
        env.step(env.data.ctrl.copy())
    assert len(task.counter.pressed) == 2
    # A second script takes over from the current command and finishes the password.
    _run_script(env, press_script(task, env.data, rng, "quick", 2, 4))
    assert env.success and env.done


def test_press_script_refuses_a_range_outside_the_password() -> None:
    env = sim.make_env("variable_password", render=False)
    env.reset(seed=0)
    task = env.task_state
    assert isinstance(task, PasswordEpisode)
    for start, end in [(2, 1), (-1, 2), (0, 5)]:
        with pytest.raises(ValueError, match="start_press"):
            press_script(task, env.data, np.random.default_rng(0), "steady", start, end)
    assert list(press_script(task, env.data, np.random.default_rng(0), "steady", 2, 2)) == []


@pytest.mark.parametrize("drift", [False, True])
def test_freeze_script_hovers_without_pressing_and_returns_above_the_start(drift: bool) -> None:
    env = sim.make_env("fixed_password", render=False)
    env.reset(seed=1)
    task = env.task_state
    assert isinstance(task, PasswordEpisode)
    rng = np.random.default_rng(2)
    _run_script(env, press_script(task, env.data, rng, "steady", 0, 1))
    start = env.data.ctrl.copy()
    downs = []
    actions = []
    for a in freeze_script(task, env.data, rng, start, hold_s=3.0, drift_to_wrong=drift):
        actions.append(a)
        env.step(a)
        downs.append(task.counter.is_down)
    assert len(actions) == round(3.0 / STEP_S)
    assert not any(downs) and len(task.counter.pressed) == 1
    xyz = np.array(actions)[:, :3]
    assert xyz[:, 2].min() >= buttons.press_motion_z()[0] - 1e-9
    assert np.allclose(xyz[-1, :2], start[:2]) and np.allclose(np.array(actions)[:, 3], start[3])
    travel = np.linalg.norm(xyz[:, :2] - start[:2], axis=1).max()
    if not drift:
        assert travel < 1e-9
    else:
        nxt = task.target[1]
        wrong = [p for p, lab in zip(task.positions, task.labels, strict=True) if lab != nxt]
        closest = min(np.linalg.norm(xyz[:, :2] - p, axis=1).min() for p in wrong)
        assert travel > 0.05 and closest < 1e-6  # it went right over a wrong button


def test_password_operators_are_told_the_task_horizon() -> None:
    for task in PASSWORD_TASKS:
        ep = get_spec(task).make(np.random.default_rng(0))
        assert ep.horizon_s == get_spec(task).horizon_s  # type: ignore[attr-defined]


def test_dwell_waits_after_every_press_in_a_longer_horizon_and_is_no_default() -> None:
    """`dwell` (the latency ablation's pacing) leaves >= 2.5 s from each release to the next
    press, where `steady` leaves about 1 s, and finishes in its longer horizon."""
    task = "variable_password"
    assert recording_horizon_s(task, ["steady"]) == get_spec(task).horizon_s
    assert recording_horizon_s(task, ["steady", "dwell"]) == 1.75 * get_spec(task).horizon_s
    assert "dwell" not in TRAINING_MIX and "dwell" not in HELD_OUT
    gaps = {}
    for style in ("steady", "dwell"):
        down, success = down_signal(task, 0, style)
        assert success
        presses = press_intervals(down)
        gaps[style] = [(on - off) * STEP_S for (_, off), (on, _) in itertools.pairwise(presses)]
    assert min(gaps["dwell"]) >= 2.5 > max(gaps["steady"])


def test_a_recording_writes_its_horizon_in_the_metadata(tmp_path: Path) -> None:
    task = "variable_password"
    horizon = recording_horizon_s(task, ["dwell"])
    env = sim.make_env(task, image_size=16, horizon_s=horizon)
    res = record_episode(task, 0, tmp_path, env=env, style="dwell")
    env.close()
    assert res.path is not None and res.duration_s > get_spec(task).horizon_s / 2
    with open_episode(res.path) as ep:
        assert float(ep.metadata("bpp.episode")["horizon_s"]) == horizon
