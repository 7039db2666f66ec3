"""Appearance options (sim/appearance.py): each renders and is recorded in the episode
metadata, the scenes behave the same with and without them (same actions, presses and
success per seed), bad options are refused in one line, and bpp-eval's env follows the
run's recorded demos. Real MuJoCo rendering and the real MCAP writer."""

from __future__ import annotations

import json

import numpy as np
import pytest

from data_schemas.readers import open_episode
from sim.appearance import KEYPAD_TOPIC, Appearance, AppearanceError
from sim.cli import main as sim_main
from sim.env import CAMERA_TOPICS, make_env
from sim.record import record_episode
from trainer.evaluation.evaluate import run_env

TOP = CAMERA_TOPICS["top"]


def _rollout(appearance: str, seed: int) -> tuple[np.ndarray, list[str], bool]:
    """Physics-only expert episode: (T, 4) actions, the presses, success."""
    env = make_env("fixed_password", render=False, appearance=appearance)
    obs = env.reset(seed=seed)
    policy, actions = env.expert("deliberate"), []
    while not env.done:
        actions.append(policy(obs))
        obs = env.step(actions[-1])
    pressed = list(env.task_state.counter.pressed)  # type: ignore[attr-defined]
    return np.stack(actions), pressed, env.success


@pytest.mark.parametrize("seed", [0, 7])
def test_appearance_changes_nothing_that_happens(seed):
    base = _rollout("", seed)
    styled = _rollout("colour_caps,keypad_camera", seed)
    np.testing.assert_array_equal(base[0], styled[0])
    assert base[1:] == styled[1:] and base[1] == list("1112134") and base[2]


def test_each_option_renders_and_is_recorded(tmp_path):
    got = {}
    for app in ("", "colour_caps", "colour_caps,keypad_camera"):
        res = record_episode("fixed_password", 3, tmp_path / (app or "none"), 32, appearance=app)
        assert res.path is not None
        with open_episode(res.path) as ep:
            meta = ep.metadata("bpp.episode")
            t = int(ep.topics[TOP].times_ns[0])
            got[app] = ep.frames(TOP, [t])[t].rgb().astype(int)
            assert meta["appearance"] == app
            assert (KEYPAD_TOPIC in ep.topics) == ("keypad_camera" in app)
            if "keypad_camera" in app:
                assert ep.topics[KEYPAD_TOPIC].count == ep.topics[TOP].count
    # the colour caps are visible in the 32 px top view; the keypad camera adds none there
    assert np.abs(got["colour_caps"] - got[""]).sum(-1).max() > 60
    assert np.abs(got["colour_caps,keypad_camera"] - got["colour_caps"]).max() <= 2


def test_the_caps_colours_sit_where_the_digits_are():
    env = make_env("fixed_password", image_size=64, appearance="colour_caps,keypad_camera")
    obs = env.reset(seed=5)
    kp = obs.images[KEYPAD_TOPIC].reshape(-1, 3).astype(int)
    env.close()
    # the four digits of the password are red, green, blue and yellow caps in the view
    for rgb in ((220, 30, 30), (30, 160, 50), (35, 70, 225), (240, 215, 30)):
        near = np.abs(kp - np.asarray(rgb)).sum(1) < 120
        assert near.sum() >= 8, rgb


@pytest.mark.parametrize(
    ("task", "text", "msg"),
    [
        ("fixed_password", "shiny", "unknown appearance option 'shiny'; known: colour_caps"),
        ("drawer_search", "colour_caps", "colour_caps applies to fixed_password, variable_"),
    ],
)
def test_bad_options_are_refused_in_one_line(tmp_path, capsys, task, text, msg):
    with pytest.raises(AppearanceError, match=msg.replace("(", r"\(")):
        Appearance.parse(text, task)
    assert sim_main(["record", task, str(tmp_path / "out"), "--appearance", text]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("bpp-sim: --appearance: ") and msg in err[0]
    assert not (tmp_path / "out").exists()


def test_text_round_trips_in_declaration_order():
    a = Appearance.parse("keypad_camera, colour_caps")
    assert a.text() == "colour_caps,keypad_camera" and Appearance.parse(a.text()) == a
    assert Appearance.parse("none").text() == "" == Appearance().text()


def test_evaluation_builds_the_scene_the_demos_were_recorded_in(tmp_path):
    res = record_episode("fixed_password", 1, tmp_path / "demos", 24, appearance="keypad_camera")
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"episodes": [str(res.path)]}))
    env = run_env(run, "fixed_password", default_size=32)
    assert env.appearance == Appearance(keypad_camera=True) and env.image_size == 24
    assert KEYPAD_TOPIC in env.reset(seed=1).images
    env.close()
    # demos from before appearance options (no field): the paper's scene at the run's size
    (run / "config.json").write_text(json.dumps({"episodes": []}))
    plain = run_env(run, "fixed_password", default_size=32)
    assert plain.appearance == Appearance() and plain.image_size == 32
