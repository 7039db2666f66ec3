"""Diagnostics that localize a policy failure, run through the real rollout path.

- `ExpertPolicy`: the sim's scripted expert behind the policy interface. Driven by
  `rollout.run_episode` it must reach the expert's own success rate; if it does not, the
  env, action or timing path is broken, not the learned policy.
- `HandoverPolicy` and `probe_handover`: the expert drives an episode of a password task
  until its k-th press is released (k = 0: just after the start), then the learned policy
  takes over. Which button it presses next, against the password's k-th digit, says
  whether it uses its memory and task inputs on states the expert visits. At the handover
  the policy is also asked for a chunk with one input changed (the task vector's digits
  shifted, the oracle's count moved on, the newest keyframe dropped) under the same
  sampler noise: how far the chunk moves, in action standard deviations, says how much the
  policy reacts to that input.

A held-out seed range keeps these states apart from the demos (seeds 0, 1, ...).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from data_schemas.records import encode
from data_schemas.tasks import Task
from sim.env import CAMERA_TOPICS, SimEnv
from sim.env import Observation as SimObservation
from trainer.evaluation.online_detectors import Detector
from trainer.evaluation.rollout import RolloutConfig, run_episode
from trainer.policy.chunk_policy import PolicyWrapper
from trainer.policy.loaded import LoadedPolicy, PolicyConfig
from trainer.policy.observation import Observation

#: Seconds after a press is released before the learned policy takes over.
HANDOVER_DELAY_S = 0.2
#: Control steps per expert chunk before the handover (0.1 s at 50 Hz).
EXPERT_CHUNK = 5
#: Seconds the learned policy gets to make its next press.
PRESS_WINDOW_S = 5.0


def expert_config(env: SimEnv, chunk: int) -> PolicyConfig:
    """A `PolicyConfig` for the scripted expert: every camera, no memory inputs."""
    return PolicyConfig(
        task=env.spec.name,
        method="expert",
        cameras=tuple(CAMERA_TOPICS.values()),
        image_size=env.image_size,
        chunk=chunk,
        action_dim=env.action_dim,
        proprio_dim=env.proprio_dim,
        task_dim=env.spec.task_vector_dim,
        oracle_dim=0,
        max_keyframes=0,
        history_len=0,
        history_horizon_s=0.0,
        history_stride_s=0.0,
        control_rate_hz=float(env.control_hz),
        obs_rate_hz=float(env.camera_hz),
    )


class ExpertPolicy:
    """The env's scripted expert (operator `style`, a name in `sim.styles.STYLES`) as a
    chunking policy: `act` returns its next `chunk` commands (the rollout executes all of
    them when `execute_steps` equals `chunk`)."""

    def __init__(
        self,
        env: SimEnv,
        chunk: int,
        config: PolicyConfig | None = None,
        style: str = "steady",
    ) -> None:
        self.env, self.chunk, self.style = env, chunk, style
        self.config = config or expert_config(env, chunk)
        self._script: Callable[[SimObservation], np.ndarray] | None = None

    def reset(self, seed: int = 0) -> None:
        del seed  # the expert's randomness is the env's (seeded by env.reset)
        self._script = self.env.expert(self.style)

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None:
        del obs_images, t_s

    def act(self, obs: Observation) -> np.ndarray:
        """(chunk, 4) float32: the script's next commands (it reads the sim state, not
        `obs`)."""
        del obs
        if self._script is None:
            self.reset()
        assert self._script is not None
        unread: Any = None  # the script ignores its argument
        return np.stack([self._script(unread) for _ in range(self.chunk)]).astype(np.float32)


def shifted_password(task_vector: np.ndarray, digits: int = 3) -> np.ndarray:
    """A password task vector ((L * digits,) one-hot rows) with every digit moved on by one
    (1 -> 2 -> 3 -> 1): each position then asks for a different button."""
    rows = np.asarray(task_vector, np.float32).reshape(-1, digits)
    return np.roll(rows, 1, axis=1).reshape(-1)


@dataclass
class HandoverRecord:
    """One handover: the expert made `k` presses, then the policy pressed `pressed`."""

    seed: int
    k: int
    want: str
    pressed: str | None = None
    #: Episode time of the handover, s (None until the policy has taken over).
    t_handover_s: float | None = None
    #: Mean |chunk change| in action std when an input was changed at the handover.
    moves: dict[str, float] = field(default_factory=dict)


class HandoverPolicy(PolicyWrapper):
    """The expert until press `k` is released (+ `HANDOVER_DELAY_S`), then `learned` until
    its first press (recorded) or `PRESS_WINDOW_S`, when the episode is ended.

    Before the handover the learned policy observes every frame (naive/ptp windows fill as
    in a rollout of its own); at the handover it is asked for counterfactual chunks."""

    def __init__(
        self, env: SimEnv, learned: LoadedPolicy, k: int, execute_steps: int | None
    ) -> None:
        super().__init__(learned)
        self.env, self.k = env, k
        # The expert drives in short chunks (the rollout runs a chunk whole, or its first
        # `execute_steps`), so the handover comes within 0.1 s of its moment and never
        # after the expert's next press.
        self.expert = ExpertPolicy(
            env, min(EXPERT_CHUNK, execute_steps or EXPERT_CHUNK), learned.config
        )
        self.record: HandoverRecord | None = None
        self._released_at: float | None = None

    def reset(self, seed: int = 0) -> None:
        self.expert.reset(seed)
        super().reset(seed)
        self._released_at = None
        task = self.env.task_state
        want = task.target[self.k] if hasattr(task, "target") else ""
        self.record = HandoverRecord(seed, self.k, want)

    def _ready(self, t_s: float) -> bool:
        counter = self.env.task_state.counter  # type: ignore[attr-defined]
        if len(counter.pressed) != self.k or counter.is_down:
            return False
        if self.k == 0:
            return t_s >= 0.6  # after the expert's opening grip
        if self._released_at is None:
            self._released_at = t_s
        return t_s - self._released_at >= HANDOVER_DELAY_S

    def act(self, obs: Observation) -> np.ndarray:
        assert self.record is not None and obs.t_s is not None
        rec, t_s = self.record, obs.t_s
        if rec.t_handover_s is None and not self._ready(t_s):
            if self.config.history_len:
                self.learned.observe(obs.images, t_s)
            return self.expert.act(obs)
        pressed = self.env.task_state.counter.pressed  # type: ignore[attr-defined]
        late = rec.t_handover_s is not None and t_s > rec.t_handover_s + PRESS_WINDOW_S
        if len(pressed) > self.k or late:
            rec.pressed = pressed[self.k] if len(pressed) > self.k else None
            # Nothing more to learn from this episode: end it at the next step.
            self.env.task_state.done = True
            return np.asarray(obs.proprio, np.float32)[None, :4]
        if rec.t_handover_s is None:
            rec.t_handover_s = t_s
            rec.moves = self._moves(obs, t_s)
        return self.learned.act(obs)

    def _moves(self, obs: Observation, t_s: float) -> dict[str, float]:
        """Chunk change (mean |delta| / action std) per changed input, same noise."""
        std = np.asarray(self.learned.stats.action_std, np.float32)
        changed: dict[str, Observation] = {}
        c = self.config
        if c.task_dim and c.task_dim % 3 == 0 and obs.task_vector is not None:
            tv = shifted_password(np.asarray(obs.task_vector))
            changed["task_vector"] = replace(obs, task_vector=tv)
        if c.oracle_dim and obs.oracle is not None:
            changed["oracle"] = replace(obs, oracle=np.roll(np.asarray(obs.oracle), 1))
        if c.max_keyframes and obs.keyframe_images:
            changed["keyframes"] = replace(obs, keyframe_images=list(obs.keyframe_images)[:-1])
        moves: dict[str, float] = {}
        if not changed:
            return moves
        self.learned.reseed(1234)
        base = self.learned.act(obs)
        for name, alt_obs in changed.items():
            self.learned.reseed(1234)  # the same sampler noise as `base`
            alt = self.learned.act(alt_obs)
            moves[name] = float(np.mean(np.abs(alt - base) / std))
        self.learned.reseed(int(t_s * 1000))
        return moves


def probe_handover(
    env: SimEnv,
    learned: LoadedPolicy,
    task: Task,
    seeds: Sequence[int],
    detector: Detector | None,
    execute_steps: int | None,
    presses: Sequence[int] | None = None,
) -> list[HandoverRecord]:
    """Handover records for each seed and each k in `presses` (default 0..L-1)."""
    out: list[HandoverRecord] = []
    for seed in seeds:
        env.reset(seed=seed)
        n = len(env.task_state.target)  # type: ignore[attr-defined]
        for k in presses if presses is not None else range(n):
            pol = HandoverPolicy(env, learned, k, execute_steps)
            run_episode(env, pol, task, seed, RolloutConfig(execute_steps), detector)
            assert pol.record is not None
            out.append(pol.record)
    return out


@dataclass(frozen=True)
class HandoverSummary:
    """Per-run aggregate of handover records."""

    n: int
    next_press_correct: float
    #: The same per handover point: presses the expert made before it (k) -> rate.
    by_k: dict[int, float]
    no_press: float
    moves: dict[str, float]

    def to_json(self) -> dict[str, Any]:
        return encode(self)


def _correct(records: Sequence[HandoverRecord]) -> float:
    return sum(r.pressed == r.want for r in records) / max(1, len(records))


def summarize_handover(records: Sequence[HandoverRecord]) -> HandoverSummary:
    keys = sorted({k for r in records for k in r.moves})
    ks = sorted({r.k for r in records})
    return HandoverSummary(
        n=len(records),
        next_press_correct=_correct(records),
        by_k={k: _correct([r for r in records if r.k == k]) for k in ks},
        no_press=sum(r.pressed is None for r in records) / max(1, len(records)),
        moves={k: float(np.mean([r.moves[k] for r in records if k in r.moves])) for k in keys},
    )
