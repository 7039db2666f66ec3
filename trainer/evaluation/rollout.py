"""One closed-loop episode of a trained policy in a sim env, with the detector in the loop.

Per 50 Hz control step at sim time t:
1. if a query is due (the task's rate), the detector is asked about the current frames
   (and the ground-truth signals latched since the previous query, for the stub);
   its answer is released `latency` s later on the sim clock;
2. answers released by t update the rising-edge keyframes; a keyframe's images are the
   frames of its query time;
3. every `execute_steps` steps (default: once the whole chunk has run) the policy plans a
   new chunk from the current observation
   and *all* keyframes detected so far (paper sec. 4: no latency mask at inference); the
   chunk's first `execute_steps` actions run open-loop.

Frames the policy sees are JPEG round-tripped at the recording quality, so they match the
recorded frames it was trained on. History methods (naive/ptp) get every new camera frame
through `policy.observe` (the camera rate); oracle policies get `Observation.oracle`.

Each step goes through the robot runtime (`trainer.evaluation.runtime.Runtime`, the API a real robot
uses) with the detector asked inline instead of in a background thread: the sim waits for
a VLM's answer and the sim clock does not.

A shift (`trainer.evaluation.shifts.ShiftDriver`) may take the controls for scripted segments: the
detector and the policy's history go on seeing every frame, the policy is not asked to act,
and once control comes back it plans a fresh chunk.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

import sim.robot as robot
from data_schemas.tasks import Task
from sim.env import NS_PER_STEP, Observation, SimEnv
from trainer.evaluation.eval_choices import (
    DEFAULT_EXECUTE_STEPS as DEFAULT_EXECUTE_STEPS,  # measured
)
from trainer.evaluation.keyframe_loop import latch as latch  # where tests and older callers look
from trainer.evaluation.online_detectors import DetectedKeyframe, Detector
from trainer.evaluation.runtime import RobotObservation, Runtime, RuntimeOptions
from trainer.evaluation.shifts import ShiftDriver
from trainer.policy.chunk_policy import ChunkPolicy as ChunkPolicy  # defined apart: no MuJoCo there
from trainer.policy.chunk_policy import jpeg_roundtrip as jpeg_roundtrip


class Recorder(Protocol):
    """Takes every observation and commanded action of a rollout (`sim.record.EpisodeRecorder`
    writes them as an episode file)."""

    def observe(self, obs: Observation) -> None: ...

    def act(self, t_ns: int, action: np.ndarray) -> None: ...


@dataclass(frozen=True)
class RolloutConfig:
    """How one episode runs. `max_steps` None: the task's horizon (env.done)."""

    #: Actions of each chunk run open-loop before re-planning; None: the whole chunk.
    execute_steps: int | None = DEFAULT_EXECUTE_STEPS
    max_steps: int | None = None
    #: JPEG quality for the round trip of policy frames (0: feed raw renders).
    jpeg_quality: int = 90
    #: Keep every camera frame for videos/filmstrips.
    keep_frames: bool = False
    #: Detector query rate, Hz; None: the task's rate (what offline labeling used).
    query_rate_hz: float | None = None


@dataclass
class EpisodeResult:
    """One rollout. Times are ns on the episode clock; `wall_s` is seconds of wall time.

    `frames`: (t_ns, camera -> (H, W, 3) uint8) at each camera tick when kept.
    """

    seed: int
    score: float
    success: bool
    steps: int
    sim_s: float
    keyframes: list[DetectedKeyframe]
    queries: int
    answers: dict[str, int]
    policy_calls: int
    wall_s: float
    policy_s: float
    frames: list[tuple[int, dict[str, np.ndarray]]] = field(default_factory=list)
    keyframe_images: list[dict[str, np.ndarray]] = field(default_factory=list)
    #: The episode's shift (`ShiftPlan.to_json`), the control steps it scripted, and the
    #: episode times (s) when it handed control back and when the policy first acted.
    shift: dict[str, Any] | None = None
    scripted_steps: int = 0
    handback_s: float | None = None
    first_act_s: float | None = None
    #: Whether the task ended the episode itself (a password entered, the button released)
    #: rather than the horizon or --max-steps, and the task's `(O,)` oracle state at the end
    #: (one-hot press count or lemons in the bowl; drawer_search: the drawers checked):
    #: where a failed episode stopped.
    task_ended: bool = False
    final_oracle: list[float] = field(default_factory=list)

    def to_json(self) -> dict[str, Any]:
        return {
            "shift": self.shift,
            "scripted_steps": self.scripted_steps,
            "handback_s": self.handback_s,
            "first_act_s": self.first_act_s,
            "seed": self.seed,
            "score": self.score,
            "success": self.success,
            "steps": self.steps,
            "sim_s": round(self.sim_s, 3),
            "keyframes": [
                {
                    "query": k.query,
                    "t_s": round(k.t_ns / 1e9, 3),
                    "detected_s": round(k.detected_ns / 1e9, 3),
                }
                for k in self.keyframes
            ],
            "queries": self.queries,
            "answers": self.answers,
            "policy_calls": self.policy_calls,
            "task_ended": self.task_ended,
            "final_oracle": self.final_oracle,
        }


def run_episode(
    env: SimEnv,
    policy: ChunkPolicy,
    task: Task,
    seed: int,
    cfg: RolloutConfig,
    detector: Detector | None,
    shift: ShiftDriver | None = None,
    recorder: Recorder | None = None,
) -> EpisodeResult:
    """Roll out `policy` on episode `seed` of `env`; `detector` is needed by bpp only;
    `shift` scripts the segments of a shifted evaluation; `recorder` is handed every
    observation and action (scripted ones too)."""
    t_wall = time.perf_counter()
    if policy.config.needs.keyframes and detector is None:
        raise ValueError(f"{policy.config.method} rollouts need a detector")
    # The robot runtime with the detector asked inline: the sim clock stands still while
    # it answers, and its answer counts `latency` s of sim time after its query.
    opts = RuntimeOptions(cfg.execute_steps, cfg.query_rate_hz, cfg.jpeg_quality)
    rt = Runtime(policy, task, detector, opts, inline=True)
    obs = env.reset(seed=seed)
    rt.reset(obs.task_vector, seed)
    if recorder is not None:
        recorder.observe(obs)
    if shift is not None:
        shift.start(env, seed)
    last_action = np.asarray(env.data.ctrl, np.float64).copy()
    first_act_s: float | None = None
    kept: list[tuple[int, dict[str, np.ndarray]]] = []
    steps = 0
    limit = cfg.max_steps if cfg.max_steps is not None else 1 << 30
    while True:
        fresh = bool(obs.new_frames) or steps == 0
        if fresh and cfg.keep_frames:
            kept.append((obs.t_ns, dict(obs.images)))
        view = RobotObservation(obs.images, obs.proprio, fresh, obs.signals, obs.oracle)
        t_s = obs.t_ns / 1e9
        if env.done or steps >= limit:
            rt.detect(view, t_s)  # the final observation is asked too
            break
        scripted = shift.override(env, last_action) if shift is not None else None
        if scripted is not None:
            rt.observe(view, t_s)  # the policy plans afresh once it has the controls back
            action = scripted
        else:
            chunk = rt.step(view, t_s)
            if chunk.fresh and first_act_s is None:
                first_act_s = t_s
            action = np.asarray(chunk.action, np.float64)
        if recorder is not None:
            recorder.act(obs.t_ns, robot.clip_action(action))  # as the env applies it
        obs = env.step(action)
        last_action = action
        steps += 1
        if recorder is not None:
            recorder.observe(obs)
    answers = rt.answers
    counts = {a: answers.count(a) for a in ("yes", "no", "unknown")}
    return EpisodeResult(
        seed=seed,
        score=env.score,
        success=env.success,
        steps=steps,
        sim_s=steps * NS_PER_STEP / 1e9,
        keyframes=rt.keyframes,
        queries=rt.queries,
        answers=counts,
        policy_calls=rt.plans,
        wall_s=time.perf_counter() - t_wall,
        policy_s=rt.policy_s,
        frames=kept,
        keyframe_images=rt.keyframe_images if cfg.keep_frames else [],
        shift=shift.plan.to_json() if shift is not None and shift.name != "none" else None,
        scripted_steps=shift.scripted_steps if shift is not None else 0,
        handback_s=_seconds(shift.handback_ns) if shift is not None else None,
        first_act_s=first_act_s,
        task_ended=bool(env.task_state.done),
        final_oracle=[round(float(v), 3) for v in obs.oracle],
    )


def _seconds(t_ns: int | None) -> float | None:
    return None if t_ns is None else round(t_ns / 1e9, 3)
