"""The closed-loop environment: `make_env(task, seed=..., image_size=...)`.

Timing: the control loop runs at 50 Hz (10 physics steps of 2 ms per `step`); cameras tick
at 15 Hz on the same clock: a frame is rendered at control step k when a 15 Hz tick fell in
(t_{k-1}, t_k], and is stamped t_k. Observations hold the newest frame of each camera, exactly
as a recorded episode shows them (`sim.record` writes what this env returns).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass

import mujoco
import numpy as np

import sim.robot as robot
from data_schemas.errors import BppError
from sim.appearance import KEYPAD_CAMERA, KEYPAD_TOPIC, Appearance
from sim.render import CameraRenderer
from sim.scene import build_model
from sim.styles import get_style, recording_horizon_scale
from sim.tasks import TASKS
from sim.tasks.base import TaskEpisode, TaskSpec

CONTROL_HZ = 50
CAMERA_HZ = 15
PHYSICS_PER_CONTROL = 10
#: Image topic per camera name in recorded episodes.
CAMERA_TOPICS = {"top": "/cam_top/image/compressed", "wrist": "/cam_wrist/image/compressed"}
NS_PER_STEP = 1_000_000_000 // CONTROL_HZ


class UnknownTaskError(BppError):
    """A sim task name that is not in `sim.TASKS`."""


@dataclass(frozen=True)
class Observation:
    """What the robot sees at `t_ns` (ns, episode clock starting at 0).

    images: camera topic -> `(H, W, 3) uint8` RGB, the newest frame at or before `t_ns`.
    proprio: `(5,) float32` joint positions (m), in `robot.JOINT_NAMES` order.
    task_vector: `(V,) float32`. signals: ground-truth keyframe signals.
    oracle: `(O,) float32` privileged task state. new_frames: topics rendered at this step.
    """

    t_ns: int
    images: dict[str, np.ndarray]
    proprio: np.ndarray
    task_vector: np.ndarray
    signals: dict[str, bool]
    oracle: np.ndarray
    new_frames: tuple[str, ...] = ()
    velocity: np.ndarray | None = None


def get_spec(task: str) -> TaskSpec:
    try:
        return TASKS[task]
    except KeyError:
        raise UnknownTaskError(
            f"unknown sim task {task!r}; known: {', '.join(sorted(TASKS))} (see bpp-sim list)"
        ) from None


class SimEnv:
    """One task's env. `reset(seed)` builds a freshly randomized episode."""

    control_hz = CONTROL_HZ
    camera_hz = CAMERA_HZ
    action_dim = len(robot.ACTION_NAMES)
    proprio_dim = len(robot.JOINT_NAMES)

    def __init__(
        self,
        task: str,
        seed: int = 0,
        image_size: int = 128,
        render: bool = True,
        appearance: Appearance = Appearance(),
        horizon_s: float | None = None,
    ) -> None:
        self.spec = get_spec(task)
        #: The episode's time limit, s: the task's unless a recording's pacing needs longer.
        self.horizon_s = self.spec.horizon_s if horizon_s is None else float(horizon_s)
        appearance.check(task)  # refuses options the task has no use for
        self.appearance = appearance
        #: Camera name in the model -> image topic, as recorded.
        self.camera_topics = dict(CAMERA_TOPICS)
        if appearance.keypad_camera:
            self.camera_topics[KEYPAD_CAMERA] = KEYPAD_TOPIC
        self.render = render
        self.seed = seed
        self.image_size = image_size
        self._episode = 0
        self._renderer: CameraRenderer | None = None
        self.physics_s = 0.0
        self.render_s = 0.0
        self.task_vector = np.zeros(self.spec.task_vector_dim, np.float32)

    # -- episode state
    @property
    def score(self) -> float:
        return float(self._task.score)

    @property
    def success(self) -> bool:
        return bool(self._task.success)

    @property
    def done(self) -> bool:
        return bool(self._task.done) or self._k * NS_PER_STEP >= self.horizon_s * 1e9

    @property
    def task_state(self) -> TaskEpisode:
        """The current episode's task logic and privileged state (for experts and tests)."""
        return self._task

    @property
    def t_ns(self) -> int:
        return self._k * NS_PER_STEP

    def reset(self, seed: int | None = None) -> Observation:
        """Start a new episode (seed: `seed`, else the env seed plus the episode count)."""
        if seed is None:
            seed = self.seed + self._episode
        self._episode += 1
        self.episode_seed = seed
        self._rng = np.random.default_rng(seed)
        self._task = self.spec.make(self._rng)
        self.model = build_model(self._task.parts(self.appearance))
        self.data = mujoco.MjData(self.model)
        self.data.qpos[:3] = robot.HOME[:3]
        self.data.qpos[3:5] = robot.HOME[3]
        self.data.ctrl[:] = robot.HOME
        self._task.bind(self.model, self.data)
        mujoco.mj_forward(self.model, self.data)
        self.task_vector = np.asarray(self._task.task_vector, np.float32)
        if self._renderer is not None:
            self._renderer.close()
        if self.render:
            self._renderer = CameraRenderer(self.model, tuple(self.camera_topics), self.image_size)
        self._k = 0
        self._images: dict[str, np.ndarray] = {}
        self._expert_rng = np.random.default_rng([seed, 1])
        return self._observe(render=True)

    def step(self, action: np.ndarray) -> Observation:
        """Apply `action` (`(4,)` joint targets, m) for one 20 ms control step."""
        a = robot.clip_action(action)
        self.data.ctrl[:] = a
        t0 = time.perf_counter()
        mujoco.mj_step(self.model, self.data, nstep=PHYSICS_PER_CONTROL)
        self._k += 1
        self._task.after_step(self.data, a, self._k / CONTROL_HZ)
        self.physics_s += time.perf_counter() - t0
        tick = (self._k * CAMERA_HZ) // CONTROL_HZ != ((self._k - 1) * CAMERA_HZ) // CONTROL_HZ
        return self._observe(render=tick)

    def _observe(self, render: bool) -> Observation:
        new: tuple[str, ...] = ()
        if render and self._renderer is not None:
            t0 = time.perf_counter()
            frames = self._renderer.render(self.data)
            self.render_s += time.perf_counter() - t0
            self._images = {self.camera_topics[c]: img for c, img in frames.items()}
            new = tuple(self._images)
        return Observation(
            t_ns=self.t_ns,
            images=dict(self._images),
            proprio=self.data.qpos[:5].astype(np.float32),
            task_vector=self.task_vector,
            signals=self._task.signals(),
            oracle=self._task.oracle(),
            new_frames=new,
            velocity=self.data.qvel[:5].astype(np.float32),
        )

    def expert(self, style: str = "steady") -> Callable[[Observation], np.ndarray]:
        """The scripted expert for the current episode, in operator `style` (a name in
        `sim.styles.STYLES`): a callable obs -> `(4,)` action.

        It reads the simulator state (privileged, as a teleoperator sees the scene) and keeps
        the last command once its script ends. An unknown style raises `UnknownStyleError`."""
        get_style(style)
        gen: Iterator[np.ndarray] = self._task.expert(self.data, self._expert_rng, style)
        last = [robot.HOME.copy()]

        def policy(obs: Observation) -> np.ndarray:
            del obs
            nxt = next(gen, None)
            if nxt is not None:
                last[0] = nxt
            return last[0].copy()

        return policy

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def recording_horizon_s(task: str, styles: Sequence[str]) -> float:
    """The time limit of a recording of `task` in operator `styles`, s: the task's horizon
    times the largest of the styles' factors (one horizon for every episode of it)."""
    return get_spec(task).horizon_s * recording_horizon_scale(styles)


def make_env(
    task: str,
    seed: int = 0,
    image_size: int = 128,
    render: bool = True,
    appearance: str | Appearance = "",
    horizon_s: float | None = None,
) -> SimEnv:
    """The env for sim task `task` (a name in `sim.TASKS`); call `reset()` before `step()`.

    `render=False` skips the cameras (observations then hold no images), for physics-only
    rollouts. `appearance`: `sim.appearance` options (names, comma-separated, or parsed),
    which change what the cameras show and nothing else; raises `AppearanceError` for an
    unknown one or one the task has no use for. `horizon_s`: the time limit, s (None: the
    task's; a slower pacing's recording and its evaluation set a longer one)."""
    if isinstance(appearance, str):
        appearance = Appearance.parse(appearance, task)
    return SimEnv(
        task,
        seed=seed,
        image_size=image_size,
        render=render,
        appearance=appearance,
        horizon_s=horizon_s,
    )
