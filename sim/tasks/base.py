"""What a task module provides: one episode's scene, event logic, scores and scripted expert.

A task is a `TaskSpec` in `sim.TASKS`; `spec.make(rng)` builds a `TaskEpisode` whose scene is
randomized from `rng` (one generator per episode seed). The env compiles `parts()`, calls
`bind()` once, then `after_step()` after every 50 Hz control step.

A sim task extends the built-in labeling task of its name (`data_schemas.tasks`, marked
`sim=True` there, importable without MuJoCo): that record states the name, the keyframe
signal, the query rate and the cameras; the spec adds what only the simulation knows. A new
sim task is its module plus one line in `sim/tasks/__init__.py`, beside its labeling task.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import mujoco
import numpy as np

from data_schemas.errors import TaskError
from data_schemas.tasks import BUILTIN_TASKS, Task
from sim.appearance import Appearance
from sim.scene import SceneParts


class TaskEpisode(Protocol):
    """One randomized episode of a task."""

    #: `(V,) float32` task conditioning (variable_password's one-hot password; else empty).
    task_vector: np.ndarray
    #: Progress in [0, 1] and whether the task is solved / over (the env also stops at the
    #: horizon).
    score: float
    success: bool
    done: bool

    def parts(self, appearance: Appearance = Appearance()) -> SceneParts:
        """The task's MJCF fragments and texture files, with `appearance`'s options (those
        that apply to the task: `sim.appearance.APPLIES`)."""
        ...

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Look up ids and set the initial state (called once after compiling)."""
        ...

    def after_step(self, data: mujoco.MjData, action: np.ndarray, t_s: float) -> None:
        """Update grasps, events, score and `done` after a control step at time `t_s`, s."""
        ...

    def signals(self) -> dict[str, bool]:
        """Ground-truth keyframe signal(s) now, e.g. `{"button_pressed": True}`."""
        ...

    def oracle(self) -> np.ndarray:
        """`(O,) float32` privileged task state (the paper's oracle one-hot)."""
        ...

    def expert(
        self, data: mujoco.MjData, rng: np.random.Generator, style: str = "steady"
    ) -> Iterator[np.ndarray]:
        """The scripted demonstrator in operator `style` (a name in `sim.styles.STYLES`;
        `steady` is the original script): yields one `(4,)` action per control step; it
        reads the simulator state (privileged) between yields and keeps its own memory."""
        ...


@runtime_checkable
class Shiftable(Protocol):
    """An episode made of discrete steps (presses, insertions) that a shifted evaluation
    (`trainer.evaluation.shifts`) can script around: another operator may do the first
    steps, the hand may freeze between them, and a state-reading expert may finish."""

    @property
    def n_steps(self) -> int:
        """Steps in a successful episode."""
        ...

    def steps_done(self) -> int:
        """Steps done so far (from the simulator's state, privileged)."""
        ...

    def at_rest(self, data: mujoco.MjData) -> bool:
        """Whether the hand is between steps (the last one finished), so it may freeze."""
        ...

    def step_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        style: str,
        start: int,
        end: int,
        start_cmd: np.ndarray | None = None,
    ) -> Iterator[np.ndarray]:
        """Steps `start .. end - 1` in operator `style` from the current command, then stop;
        `(4,)` actions, one per control step."""
        ...

    def freeze_script(
        self,
        data: mujoco.MjData,
        rng: np.random.Generator,
        start_cmd: np.ndarray,
        hold_s: float,
        drift: bool,
    ) -> Iterator[np.ndarray]:
        """Hover for `hold_s` s without doing a step (with `drift`, over a place that
        invites one), then stop."""
        ...


def labeling_task(name: str) -> Task:
    """The built-in labeling task a sim task `name` extends. Raises `TaskError` naming the
    fix when there is none, or it is not marked as a sim task or has no signal."""
    task = BUILTIN_TASKS.get(name)
    if task is None or not task.sim or not task.signal:
        raise TaskError(
            f"sim task {name!r} needs a built-in labeling task of that name with sim=True and "
            "a signal in data_schemas/tasks.py BUILTIN_TASKS"
        )
    return task


@dataclass(frozen=True)
class TaskSpec:
    """A registered sim task: its labeling task and what only the simulation knows."""

    #: The labeling task it extends (`labeling_task(name)`): name, signal, rate, cameras.
    task: Task
    #: Episode horizon, s.
    horizon_s: float
    #: Sizes of the privileged oracle state and of the task conditioning vector.
    oracle_dim: int
    task_vector_dim: int
    #: One line for `bpp-sim list`.
    summary: str
    make: Callable[[np.random.Generator], TaskEpisode]

    @property
    def name(self) -> str:
        return self.task.name

    @property
    def signal(self) -> str:
        """The `/bpp/ground_truth` signal whose rising edges are the keyframes (the one the
        labeling task's stub reads)."""
        return self.task.signal or ""


def one_hot(i: int, n: int) -> np.ndarray:
    """`(n,) float32` one-hot of `min(i, n - 1)`."""
    v = np.zeros(n, np.float32)
    v[min(max(i, 0), n - 1)] = 1.0
    return v


def body_id(model: mujoco.MjModel, name: str) -> int:
    return int(mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name))


def joint_qpos(model: mujoco.MjModel, name: str) -> int:
    """Index into `qpos` of joint `name`."""
    return int(model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)])
