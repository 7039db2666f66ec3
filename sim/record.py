"""Recording expert demonstrations as ROS 2 MCAP episodes through `data_schemas.writer`.

Recording is running the env with its expert and writing every observation and action:

- `/cam_top/image/compressed`, `/cam_wrist/image/compressed`: JPEG, at each camera tick (15 Hz)
- `/joint_states`: positions (= `Observation.proprio`) and velocities, 50 Hz
- `/action`: the commanded joint targets sent at that time, 50 Hz (none at the final state)
- `/bpp/ground_truth`: `{"signals": {...}, "oracle": [...]}` JSON, 50 Hz
- `/cam_keypad/image/compressed` as well with the `keypad_camera` appearance option
- metadata `bpp.episode`: task, seed, style (the expert's operator style), success, score,
  task_vector, image_size, appearance (`sim.appearance` options, "" for none), horizon_s
  (the episode's time limit, s), sim,
  control_hz, camera_hz

Log time = sim time, on an episode clock starting at 0 ns. `bpp-eval --record` writes a
policy's rollouts the same way (`EpisodeRecorder`), with style `policy` and the keys
policy_method, policy_run and shift added to the metadata.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

import sim.robot as robot
from data_schemas.episode import GROUND_TRUTH_TOPIC
from data_schemas.images import encode_jpeg
from data_schemas.messages import (
    COMPRESSED_IMAGE,
    JOINT_STATE,
    STRING,
    compressed_image,
    joint_state,
    string,
)
from data_schemas.writer import McapEpisodeWriter
from sim.env import Observation, SimEnv, make_env
from sim.styles import get_style

JOINT_TOPIC = "/joint_states"
ACTION_TOPIC = "/action"
METADATA = "bpp.episode"
JPEG_QUALITY = 90


@dataclass(frozen=True)
class RecordResult:
    """One recorded (or discarded) episode. Times are wall-clock seconds."""

    task: str
    seed: int
    #: The expert's operator style (`sim.styles.STYLES`).
    style: str
    path: Path | None
    success: bool
    score: float
    duration_s: float
    steps: int
    physics_s: float
    render_s: float
    encode_s: float
    other_s: float  # expert, bookkeeping and MCAP writing


def episode_path(out_dir: Path, task: str, seed: int) -> Path:
    return out_dir / f"{task}_{seed:04d}.mcap"


def ground_truth_json(obs: Observation) -> str:
    return json.dumps(
        {"signals": obs.signals, "oracle": [float(v) for v in obs.oracle]},
        separators=(",", ":"),
    )


class EpisodeRecorder:
    """Writes one episode of an env as `record_episode` does: every observation (state,
    ground truth, new frames) and every action, then the `bpp.episode` metadata.

    Whoever drives the env (the expert here, a policy in `bpp-eval --record`) calls
    `observe` after reset and after every step and `act` before every step; `close` keeps
    the file, `abort` deletes it (nothing half-written is left either way)."""

    def __init__(self, path: Path, quality: int = JPEG_QUALITY) -> None:
        self.path = path
        self.quality = quality
        #: JPEG encode time so far, s.
        self.encode_s = 0.0
        self._w = McapEpisodeWriter(path)

    def observe(self, obs: Observation) -> None:
        """Write the state, ground truth and new frames of `obs`."""
        t = obs.t_ns
        vel = obs.velocity if obs.velocity is not None else np.zeros(0)
        msg = joint_state(t, robot.JOINT_NAMES, obs.proprio.tolist(), vel.tolist())
        self._w.write(JOINT_TOPIC, JOINT_STATE, t, msg)
        self._w.write(GROUND_TRUTH_TOPIC, STRING, t, string(ground_truth_json(obs)))
        for topic in obs.new_frames:
            t0 = time.perf_counter()
            jpg = encode_jpeg(obs.images[topic], self.quality)
            self.encode_s += time.perf_counter() - t0
            frame = compressed_image(t, jpg, frame_id=topic.split("/")[1])
            self._w.write(topic, COMPRESSED_IMAGE, t, frame)

    def act(self, t_ns: int, action: np.ndarray) -> None:
        """Write the action `(A,)` commanded at episode time `t_ns`."""
        msg = joint_state(t_ns, robot.ACTION_NAMES, [float(v) for v in action])
        self._w.write(ACTION_TOPIC, JOINT_STATE, t_ns, msg)

    def close(self, env: SimEnv, style: str, **extra: str) -> Path:
        """Write the metadata of the episode `env` has just run (operator `style`, plus
        `extra` keys) and finish the file."""
        self._w.write_metadata(METADATA, {**episode_metadata(env, style), **extra})
        self._w.close()
        return self.path

    def abort(self) -> None:
        self._w.abort()


def episode_metadata(env: SimEnv, style: str) -> dict[str, str]:
    """The `bpp.episode` metadata of the episode `env` has just run."""
    return {
        "task": env.spec.name,
        "seed": str(env.episode_seed),
        "style": style,
        "success": "true" if env.success else "false",
        "score": f"{env.score:.6g}",
        "task_vector": json.dumps([float(v) for v in env.task_vector]),
        "image_size": str(env.image_size),
        "appearance": env.appearance.text(),
        "horizon_s": f"{env.horizon_s:g}",
        "sim": "true",
        "control_hz": str(env.control_hz),
        "camera_hz": str(env.camera_hz),
    }


def record_episode(
    task: str,
    seed: int,
    out_dir: Path,
    image_size: int = 128,
    keep_failed: bool = False,
    env: SimEnv | None = None,
    quality: int = JPEG_QUALITY,
    style: str = "steady",
    appearance: str = "",
) -> RecordResult:
    """Run the expert in operator `style` on episode `seed` of `task` and write
    `out_dir/<task>_<seed:04d>.mcap` (`steady` records the original script's demos).

    A failed demo is discarded (no file; `path` None) unless `keep_failed`. `appearance`:
    `sim.appearance` options of a new env (an `env` passed in has its own)."""
    get_style(style)
    env = env or make_env(task, seed=seed, image_size=image_size, appearance=appearance)
    env.physics_s = env.render_s = 0.0
    t_start = time.perf_counter()
    path = episode_path(out_dir, task, seed)
    steps = 0
    rec = EpisodeRecorder(path, quality)
    try:
        obs = env.reset(seed=seed)
        policy = env.expert(style)
        rec.observe(obs)
        while not env.done:
            action = robot.clip_action(policy(obs))
            rec.act(obs.t_ns, action)
            obs = env.step(action)
            steps += 1
            rec.observe(obs)
        keep = env.success or keep_failed
        if keep:
            rec.close(env, style)
        else:
            rec.abort()
    except BaseException:
        rec.abort()
        raise
    encode_s = rec.encode_s
    total = time.perf_counter() - t_start
    return RecordResult(
        task=task,
        seed=seed,
        style=style,
        path=path if keep else None,
        success=env.success,
        score=env.score,
        duration_s=obs.t_ns / 1e9,
        steps=steps,
        physics_s=env.physics_s,
        render_s=env.render_s,
        encode_s=encode_s,
        other_s=max(0.0, total - env.physics_s - env.render_s - encode_s),
    )
