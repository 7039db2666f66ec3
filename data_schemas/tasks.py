"""The task registry: name, keyframe prompt, cameras, query rate, keyframe cap, history.

Built-in tasks live in `BUILTIN_TASKS`; custom ones come from a TOML file (`--task-file`):

```toml
[task]
name = "pour"
prompt = "Is liquid flowing from the cup? Answer YES or NO."
rate_hz = 1.0            # optional
cameras = ["wrist"]      # optional: substrings of image topic names
use_previous = true      # optional
max_keyframes = 2        # optional
signal = "pouring"       # optional: ground-truth signal the stub reads
```
"""

from __future__ import annotations

import hashlib
import math
import re
import tomllib
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from data_schemas.errors import TaskError
from data_schemas.files import read_regular

#: What a task name may be: it becomes part of every sidecar's file name
#: (`<episode>.<task>.keyframes.json`), so never a path, a dot or a separator.
TASK_NAME = re.compile(r"[a-z][a-z0-9_]{0,63}")
#: A task file larger than this is not a task file.
MAX_TASK_FILE_BYTES = 1 << 20


def check_task_name(name: object, where: str = "task") -> str:
    """`name` if it is a safe task identifier (`[a-z][a-z0-9_]*`, at most 64), else `TaskError`."""
    if not isinstance(name, str) or TASK_NAME.fullmatch(name) is None:
        shown = repr(name)[:80]
        raise TaskError(
            f"{where}: task name {shown} is not allowed; use lower-case letters, digits and "
            "underscores, starting with a letter (e.g. 'pour_water')"
        )
    return name


#: The instruction appended to every prompt so answers are easy to parse.
ANSWER_FORMAT = "Reply with exactly one word: YES or NO."


@dataclass(frozen=True)
class Task:
    """A keyframe-labeling task."""

    name: str
    #: The yes/no question, in the task's own words (the paper's criteria, rephrased).
    prompt: str
    #: Substrings selecting image topics to show the VLM; ("wrist",) selects wrist cameras.
    cameras: tuple[str, ...] = ("wrist",)
    #: Show the previous query's frame next to the current one.
    use_previous: bool = True
    #: Query rate, Hz.
    rate_hz: float = 1.0
    #: Keep only the first N keyframes (None: all).
    max_keyframes: int | None = None
    #: Name of the `/bpp/ground_truth` signal the stub answers from (sim tasks).
    signal: str | None = None
    #: Naive-history window for the trainer: horizon and stride, seconds (paper appendix).
    history_horizon_s: float = 12.0
    history_stride_s: float = 3.0
    #: True for tasks that exist as MuJoCo scenes in `sim/`: each is extended by the
    #: `sim.tasks` spec of the same name, which takes its name and signal from here (so
    #: `bpp-sim --help` can list them without loading MuJoCo).
    sim: bool = False

    @property
    def prompt_sha256(self) -> str:
        return hashlib.sha256(self.full_prompt.encode()).hexdigest()

    @property
    def full_prompt(self) -> str:
        return f"{self.prompt.strip()}\n{ANSWER_FORMAT}"


_PREV = (
    "You see two wrist-camera images per camera: the previous observation and the current "
    "observation to label."
)

BUILTIN_TASKS: dict[str, Task] = {
    t.name: t
    for t in (
        Task(
            name="mug_replacement",
            prompt=(
                f"{_PREV} Has the robot gripper just picked up a mug? Say YES only if the "
                "gripper is now closed fully around a mug, with no gap between fingers and "
                "mug, and it was not holding a mug in the previous observation. Otherwise "
                "say NO."
            ),
            max_keyframes=2,
            history_horizon_s=12.0,
            history_stride_s=3.0,
        ),
        Task(
            name="marshmallows",
            prompt=(
                f"{_PREV} Has the robot just let marshmallows fall into the red bowl? Say "
                "YES only if the gripper is open above the red bowl now and was closed in "
                "the previous observation. Otherwise say NO."
            ),
            history_horizon_s=12.0,
            history_stride_s=3.0,
        ),
        Task(
            name="drawer_search",
            prompt=(
                "The images come from the wrist cameras of a robot that searches drawers "
                "for keys. Look only at the cabinet drawers in front of the robot, not at "
                "the background. Is a drawer open in any of the views, far enough to see "
                "inside it? Say YES if so, otherwise NO."
            ),
            use_previous=False,
            signal="drawer_open",
            history_horizon_s=25.0,
            history_stride_s=5.0,
            sim=True,
        ),
        Task(
            name="stacking_puzzle",
            prompt=(
                f"{_PREV} Has the robot gripper just picked up a puzzle piece? Say YES only "
                "if the gripper now holds a piece firmly, with no gap between fingers and "
                "piece, and held none in the previous observation. Otherwise say NO."
            ),
            max_keyframes=3,
            history_horizon_s=40.0,
            history_stride_s=8.0,
        ),
        *(
            # Both password tasks detect button presses; presses last about a second, so
            # they are queried at 2 Hz to see every one (sim/tasks/buttons.py).
            Task(
                name=name,
                prompt=(
                    f"{_PREV} Is the robot pressing one of the numbered buttons right now, "
                    "with the button pushed down? Say YES if so, otherwise NO."
                ),
                rate_hz=2.0,
                signal="button_pressed",
                history_horizon_s=4.0,
                history_stride_s=1.0,
                sim=True,
            )
            # fixed_password_layout: a control, not the paper's task (sim/tasks/fixed_password.py)
            for name in ("fixed_password", "variable_password", "fixed_password_layout")
        ),
        *(
            Task(
                name=name,
                prompt=(
                    f"{_PREV} Has the robot just let go of a lemon over the red bowl? Say YES "
                    "if the gripper is open above the bowl now and was holding a lemon in the "
                    "previous observation. Otherwise say NO."
                ),
                signal="lemon_released",
                history_horizon_s=13.0,
                history_stride_s=2.6,
                sim=True,
            )
            # ingredient_insertion_easy: a variant, not the paper's task
            # (sim/tasks/ingredient_insertion.py)
            for name in ("ingredient_insertion", "ingredient_insertion_easy")
        ),
    )
}


def get_task(name: str, task_file: Path | None = None) -> Task:
    """The task called `name`: from `task_file` when given, else the built-ins."""
    if task_file is not None:
        task = load_task_file(task_file)
        if name and name != task.name:
            raise TaskError(f"{task_file}: defines task {task.name!r}, not {name!r}; fix --task")
        return task
    try:
        return BUILTIN_TASKS[name]
    except KeyError:
        known = ", ".join(sorted(BUILTIN_TASKS))
        raise TaskError(f"unknown task {name!r}; known: {known}; or pass --task-file") from None


def load_task_file(path: Path) -> Task:
    """Read a custom task from TOML (a `[task]` table). Raises `TaskError`."""
    try:
        raw = read_regular(path, MAX_TASK_FILE_BYTES + 1)
    except OSError as e:
        raise TaskError(f"{path}: cannot read task file ({e.strerror})") from None
    if len(raw) > MAX_TASK_FILE_BYTES:
        raise TaskError(f"{path}: larger than {MAX_TASK_FILE_BYTES} bytes; not a task file")
    try:
        doc = tomllib.loads(raw.decode())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise TaskError(f"{path}: not valid TOML ({e})") from None
    table = doc.get("task", doc)
    if not isinstance(table, dict):
        raise TaskError(f"{path}: expected a [task] table")
    return task_from_dict(table, str(path))


def task_from_dict(d: dict[str, Any], where: str) -> Task:
    allowed = {f.name: f for f in fields(Task)}
    unknown = set(d) - set(allowed)
    if unknown:
        raise TaskError(f"{where}: unknown task keys {sorted(unknown)}; allowed: {sorted(allowed)}")
    for key in ("name", "prompt"):
        if not isinstance(d.get(key), str) or not d[key].strip():
            raise TaskError(f"{where}: task needs a non-empty string {key!r}")
    check_task_name(d["name"], where)
    kw: dict[str, Any] = dict(d)
    if "cameras" in kw:
        cams = kw["cameras"]
        if not isinstance(cams, list) or not all(isinstance(c, str) for c in cams) or not cams:
            raise TaskError(f"{where}: cameras must be a non-empty list of strings")
        kw["cameras"] = tuple(cams)
    for key in ("rate_hz", "history_horizon_s", "history_stride_s"):
        v = kw.get(key, 1.0)
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0 < v < math.inf:
            raise TaskError(f"{where}: {key} must be a positive finite number, got {v!r}")
    if "max_keyframes" in kw and (
        isinstance(kw["max_keyframes"], bool)
        or not isinstance(kw["max_keyframes"], int)
        or kw["max_keyframes"] < 1
    ):
        raise TaskError(f"{where}: max_keyframes must be a positive integer")
    for key in ("use_previous", "sim"):
        if key in kw and not isinstance(kw[key], bool):
            raise TaskError(f"{where}: {key} must be true or false")
    if "signal" in kw and not isinstance(kw["signal"], str):
        raise TaskError(f"{where}: signal must be a string")
    return Task(**kw)
