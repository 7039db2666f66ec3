"""The task registry and custom TOML tasks."""

from __future__ import annotations

from pathlib import Path

import pytest

from data_schemas.errors import TaskError
from data_schemas.tasks import BUILTIN_TASKS, get_task


def test_builtin_tasks_cover_the_paper() -> None:
    assert set(BUILTIN_TASKS) == {
        "mug_replacement",
        "marshmallows",
        "drawer_search",
        "stacking_puzzle",
        "fixed_password",
        "variable_password",
        "ingredient_insertion",
        "fixed_password_layout",  # a control, not the paper's: the layout as task vector
        "ingredient_insertion_easy",  # a variant, not the paper's: easier to grasp
    }
    assert BUILTIN_TASKS["stacking_puzzle"].max_keyframes == 3
    assert BUILTIN_TASKS["drawer_search"].signal == "drawer_open"
    assert BUILTIN_TASKS["ingredient_insertion"].signal == "lemon_released"
    assert BUILTIN_TASKS["fixed_password"].signal == "button_pressed"
    assert (
        BUILTIN_TASKS["drawer_search"].history_horizon_s,
        BUILTIN_TASKS["drawer_search"].history_stride_s,
    ) == (25.0, 5.0)
    for t in BUILTIN_TASKS.values():
        assert "YES" in t.full_prompt and "NO" in t.full_prompt
        assert len(t.prompt_sha256) == 64


def test_unknown_task_lists_the_known_ones() -> None:
    with pytest.raises(TaskError, match="drawer_search"):
        get_task("drawer")


def test_custom_task_from_toml(tmp_path: Path) -> None:
    f = tmp_path / "pour.toml"
    f.write_text(
        '[task]\nname = "pour"\nprompt = "Is liquid flowing?"\nrate_hz = 2.0\n'
        'cameras = ["left_wrist"]\nmax_keyframes = 2\n'
    )
    t = get_task("", f)
    assert (t.name, t.rate_hz, t.cameras, t.max_keyframes) == ("pour", 2.0, ("left_wrist",), 2)
    assert get_task("pour", f) == t
    with pytest.raises(TaskError, match="defines task 'pour'"):
        get_task("other", f)


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ('[task]\nname = "x"\n', "prompt"),
        ('[task]\nname = "x"\nprompt = "p"\nrate_hz = -1\n', "rate_hz"),
        ('[task]\nname = "x"\nprompt = "p"\ncolour = 1\n', "unknown task keys"),
        ('[task]\nname = "x"\nprompt = "p"\nmax_keyframes = 0\n', "max_keyframes"),
        ("[task\n", "TOML"),
    ],
)
def test_bad_task_files(tmp_path: Path, text: str, fragment: str) -> None:
    f = tmp_path / "t.toml"
    f.write_text(text)
    with pytest.raises(TaskError, match=fragment):
        get_task("", f)
