"""A trained run on a robot: observations in at the control rate, action chunks out, the
keyframe detector asked in the background at its own rate.

```
from trainer.evaluation.online_detectors import DetectorSettings
from trainer.evaluation.runtime import RobotObservation, Runtime

det = DetectorSettings(name="vlm", vlm="gemini", model="gemini-3-pro-preview")
with Runtime.load("runs/ds_bpp", detector=det) as rt:   # or vlm="distilled", model=DIR
    rt.reset(task_vector)                                # (V,) or None, at each episode
    while running:
        t_s = time.monotonic() - t0                      # seconds since reset
        obs = RobotObservation(images={topic: rgb}, proprio=q)   # (H, W, 3) uint8, (D,)
        chunk = rt.step(obs, t_s)                        # never waits for the detector
        robot.command(chunk.action)                      # (action_dim,) joint targets
```

Per `step(obs, t_s)`:
1. a detector query is due every 1 / rate s (the task's rate, as in labeling); it is sent
   from a background thread (`DetectorWorker`) with the current frames, and `step` returns
   without waiting. A remote VLM has several queries in flight at once;
2. answers that have landed are released in query order, at the first step after their
   arrival (their real wall-clock latency on the caller's clock, never less than the
   latency the detector reports); their rising edges are keyframes, and a keyframe's image
   is the frame of its query time. A keyframe enters the policy's conditioning only then;
3. when `execute_steps` actions of the current chunk have been handed out, one per step
   (default: all of it, the evaluator's measured best), the policy (`LoadedPolicy.act`)
   plans a new chunk from the current observation and every keyframe detected so far;
   otherwise history methods (naive, ptp) just see the frame.

The keyframe schedule and release are `trainer.evaluation.keyframe_loop.KeyframeLoop`, the same code
the closed-loop evaluator (`bpp-eval`) runs with the detector asked inline.
`benchmarks/runtime_sim.py` drives a MuJoCo task in real time through this API.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import Self

import numpy as np

from data_schemas.errors import BppError
from data_schemas.sidecar import Answer
from data_schemas.tasks import Task, get_task
from trainer.core.history import NS
from trainer.evaluation.detector_worker import DetectorWorker
from trainer.evaluation.eval_choices import DEFAULT_EXECUTE_STEPS
from trainer.evaluation.keyframe_loop import KeyframeLoop
from trainer.evaluation.online_detectors import (
    DetectedKeyframe,
    Detector,
    DetectorSettings,
    make_detector,
)
from trainer.policy.chunk_policy import ChunkPolicy, jpeg_roundtrip
from trainer.policy.loaded import PolicyConfig
from trainer.policy.observation import Observation


class RuntimeUseError(BppError):
    """The runtime was used out of order (step before reset, time going backwards)."""


@dataclass(frozen=True)
class RuntimeOptions:
    """How the runtime plans and asks."""

    #: Actions of each chunk run before re-planning; None: the whole chunk.
    execute_steps: int | None = DEFAULT_EXECUTE_STEPS
    #: Detector queries per second; None: the task's rate (what labeling used).
    query_rate_hz: float | None = None
    #: JPEG quality the policy's frames are round-tripped at (0: as given). Set it to the
    #: recording's quality when the cameras give raw frames but training read JPEGs.
    jpeg_quality: int = 0
    #: torch device of the policy.
    device: str = "cpu"


@dataclass(frozen=True)
class RobotObservation:
    """What the robot sees now.

    images: camera topic -> `(H, W, 3) uint8` RGB, the newest frame of each camera (the
    run's cameras, `rt.config.cameras`; any size, resized as in training).
    proprio: `(proprio_dim,)` joint positions in the units of the training data.
    fresh: whether `images` are new since the previous step (False: the same frames again,
    kept out of a history policy's window).
    signals: ground-truth signals for the stub detector (sim only; a robot has none).
    oracle: `(oracle_dim,)` privileged task state, oracle policies only.
    """

    images: Mapping[str, np.ndarray]
    proprio: Sequence[float] | np.ndarray
    fresh: bool = True
    signals: Mapping[str, bool] = field(default_factory=dict)
    oracle: Sequence[float] | np.ndarray | None = None


@dataclass(frozen=True)
class ActionChunk:
    """The plan in effect and this step's place in it.

    actions: `(chunk, action_dim) float32`, absolute targets in the action stream's units,
    one per control step from the step that planned them. index: this step's row (steps
    since the plan). start_s: when it was planned, s since reset. keyframes: how many
    keyframes it was conditioned on. fresh: planned at this step.
    """

    actions: np.ndarray
    index: int
    start_s: float
    keyframes: int
    fresh: bool

    @property
    def action(self) -> np.ndarray:
        """`(action_dim,) float32`: the target to command now."""
        return self.actions[self.index]


def resolve_detector(settings: DetectorSettings, run_latency_s: float) -> DetectorSettings:
    """`settings` with an unset latency filled for a live robot: a stub emulates the run's
    training Delta; a VLM adds nothing to its real latency."""
    if settings.latency_s is not None:
        return settings
    extra = run_latency_s if settings.name == "stub" else 0.0
    return dataclasses.replace(settings, latency_s=extra)


class Runtime:
    """A policy, its detector in a background thread, and one episode's keyframes.

    Not thread-safe: call `reset`/`step` from one control thread. Close it (or use `with`)
    to stop the detector thread. `inline=True` asks the detector inside `step` instead and
    takes its reported latency as the delay (the closed-loop evaluator, whose sim clock
    stands still while a VLM answers); the caller then owns and closes the detector.
    """

    def __init__(
        self,
        policy: ChunkPolicy,
        task: Task,
        detector: Detector | None = None,
        options: RuntimeOptions | None = None,
        inline: bool = False,
    ) -> None:
        self.policy = policy
        self.task = task
        self.options = options or RuntimeOptions()
        needs = policy.config.needs
        if needs.keyframes and detector is None:
            raise BppError(f"a {policy.config.method} run needs a keyframe detector")
        asks = detector if needs.keyframes else None
        self.worker = DetectorWorker(asks) if asks is not None and not inline else None
        self._inline = asks if inline else None
        self.rate_hz = self.options.query_rate_hz or task.rate_hz
        self._loop: KeyframeLoop | None = None
        self._task_vector: np.ndarray | None = None
        self._frames: dict[str, np.ndarray] = {}
        self._chunk: ActionChunk | None = None
        self._in_chunk = 0  # actions of the current chunk handed out
        self._last_ns: int | None = None
        #: Planning calls and their wall time this episode, s.
        self.plans = 0
        self.policy_s = 0.0

    @classmethod
    def load(
        cls,
        run_dir: str | Path,
        detector: Detector | DetectorSettings | None = None,
        options: RuntimeOptions | None = None,
        task: Task | None = None,
    ) -> Runtime:
        """The run's EMA policy (`trainer.policy.loaded.load_policy`) with `detector`: a detector,
        or settings for one (`make_detector`; an unset latency per `resolve_detector`).
        `task`: the run's task (default: the built-in task of its name)."""
        from trainer.policy.loaded import load_policy

        opts = options or RuntimeOptions()
        policy = load_policy(run_dir, device=opts.device)
        task = task or get_task(policy.config.task)
        if isinstance(detector, DetectorSettings):
            if not policy.config.needs.keyframes:
                detector = None  # a run without keyframes never asks
            else:
                settings = resolve_detector(detector, policy.train_cfg.delta_s)
                detector = make_detector(settings, task)
        return cls(policy, task, detector, opts)

    @property
    def config(self) -> PolicyConfig:
        """The policy's cameras, dimensions, chunk and rates."""
        return self.policy.config

    # -- episode -----------------------------------------------------------------------

    def reset(self, task_vector: Sequence[float] | np.ndarray | None = None, seed: int = 0) -> None:
        """Start an episode: `task_vector` `(task_dim,)` (None for runs without one), the
        clock restarts at t_s = 0, keyframes and history are forgotten, answers still in
        flight are dropped. `seed` seeds the action sampler (and the stub's noise)."""
        self.policy.reset(seed)
        if self.worker is not None:
            self.worker.start_episode(seed)
        if self._inline is not None:
            self._inline.start_episode(seed)
        cap = self.task.max_keyframes
        self._loop = KeyframeLoop(self._inline, self.rate_hz, cap, self.worker)
        self._task_vector = None if task_vector is None else np.asarray(task_vector, np.float32)
        self._frames = {}
        self._chunk = None
        self._in_chunk = 0
        self._last_ns = None
        self.plans = 0
        self.policy_s = 0.0

    def step(self, obs: RobotObservation, t_s: float) -> ActionChunk:
        """Feed the observation at `t_s` (s since reset, not decreasing; call at the
        control rate) and get the plan in effect. Never waits for the detector; raises
        its error (a rejected API key) once it has failed."""
        kl = self._see(obs, t_s, "step")
        pc = self.policy.config
        plan = self._chunk
        if plan is not None and self._in_chunk < min(
            self.options.execute_steps or len(plan.actions), len(plan.actions)
        ):
            if obs.fresh and pc.history_len:
                self.policy.observe(self._cams(self._frames), t_s)
            self._in_chunk += 1
            return dataclasses.replace(plan, index=self._in_chunk - 1)
        kfs = [self._cams(k) for k in kl.keyframe_images]
        t0 = time.perf_counter()
        seen = Observation(
            images=self._cams(self._frames),
            proprio=obs.proprio,
            task_vector=self._task_vector,
            keyframe_images=kfs,
            oracle=obs.oracle if pc.oracle_dim else None,
            t_s=t_s,
        )
        actions = self.policy.act(seen)
        self.policy_s += time.perf_counter() - t0
        self.plans += 1
        planned = ActionChunk(actions, 0, t_s, len(kfs), True)
        self._chunk = dataclasses.replace(planned, fresh=False)
        self._in_chunk = 1
        return planned

    def observe(self, obs: RobotObservation, t_s: float) -> None:
        """Feed a step at which something else has the controls (teleoperation, a scripted
        segment): the detector and a history policy see it, nothing is planned, and the
        next `step` plans afresh."""
        self._see(obs, t_s, "observe")
        if obs.fresh and self.policy.config.history_len:
            self.policy.observe(self._cams(self._frames), t_s)
        self._chunk = None

    def detect(self, obs: RobotObservation, t_s: float) -> None:
        """Only the detector sees this step (an episode's last observation)."""
        self._see(obs, t_s, "detect")

    def _see(self, obs: RobotObservation, t_s: float, what: str) -> KeyframeLoop:
        """Check the clock, take in new frames (JPEG round trip) and tick the keyframes."""
        kl = self._require_episode(what)
        t_ns = round(t_s * NS)
        if self._last_ns is not None and t_ns < self._last_ns:
            raise RuntimeUseError(f"{what}: t_s went backwards ({t_s} s); call reset()")
        self._last_ns = t_ns
        if obs.fresh or not self._frames:
            q = self.options.jpeg_quality
            self._frames = {c: jpeg_roundtrip(np.asarray(im), q) for c, im in obs.images.items()}
        kl.tick(t_ns, obs.images, self._frames, obs.signals)
        return kl

    # -- what the episode has seen -------------------------------------------------------

    @property
    def keyframes(self) -> list[DetectedKeyframe]:
        """Keyframes detected so far (query index, query time, when the runtime saw it)."""
        return list(self._loop.keyframes) if self._loop else []

    @property
    def keyframe_images(self) -> list[dict[str, np.ndarray]]:
        """The images the policy is conditioned on, oldest first (camera -> (H, W, 3))."""
        return list(self._loop.keyframe_images) if self._loop else []

    @property
    def queries(self) -> int:
        """Detector queries sent this episode."""
        return len(self._loop.asked_ns) if self._loop else 0

    @property
    def answers(self) -> list[Answer]:
        """The answers taken in this episode, in query order."""
        return list(self._loop.tracker.answers) if self._loop else []

    @property
    def pending(self) -> int:
        """Queries sent this episode whose answers the runtime has not taken in yet."""
        return self._loop.pending if self._loop else 0

    def wait_for_answers(self, n: int, timeout_s: float) -> bool:
        """Block until `n` answers of this episode have landed (taken in at the next step).
        For tests and scripts; a control loop never calls it. False after `timeout_s`."""
        return self.worker.wait(n, timeout_s) if self.worker is not None else n <= 0

    # -- lifecycle ---------------------------------------------------------------------

    def close(self) -> None:
        """Stop the detector thread (cancelling queries in flight) and close the detector."""
        if self.worker is not None:
            self.worker.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    def _require_episode(self, what: str) -> KeyframeLoop:
        if self._loop is None:
            raise RuntimeUseError(f"{what}: call reset(task_vector) first")
        return self._loop

    def _cams(self, images: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        return {c: images[c] for c in self.policy.config.cameras if c in images}
