"""Shifted evaluation: histories that the demonstrations do not cover (`bpp-eval --shift`).

The paper's claim is that keyframes beat raw history when deployment histories fall
outside the demonstrations. Each shift scripts part of an episode made of discrete steps
(`sim.tasks.base.Shiftable`: a password task's presses; ingredient_insertion's two
insertions, then its button press); the policy sees every frame of it (its window fills,
the detector answers) but acts only outside it:

- `none`: the policy drives the whole episode.
- `handover`: the held-out `searcher` operator (changing pace, hovering over wrong buttons
  or heading for the wrong lemon, long pauses; never in a training mix) does the first k
  steps, k in {1, 2}; then the policy finishes the episode from wherever the searcher left
  the hand.
- `freeze`: in the policy's own rollout, once step p in {1, 2} is done and the hand is at
  rest (the button released; the lemon in and the hand away from the bowl), the hand holds
  at hover for 2-4 s; in the odd-seed half of the episodes it drifts meanwhile over a wrong
  button, or over the bowl with an empty hand (never pressing or releasing); then the
  policy goes on.

A shift's choices (k or p, the hold, the drift, the searcher's randomness) are a pure
function of the episode seed, so every method meets the same shifted episodes. Both shifts
keep the task recoverable: a scripted expert that reads the steps done from the simulator
(`StateExpert`) finishes them (the gates of `benchmarks/sim_table.py --budget shift`).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from data_schemas.errors import BppError
from sim.env import SimEnv
from sim.tasks.base import Shiftable, TaskSpec

# defined apart so that bpp-eval --help lists them without this module's imports
from trainer.evaluation.eval_choices import SHIFTS as SHIFTS
from trainer.evaluation.eval_choices import ShiftName as ShiftName
from trainer.policy.loaded import PolicyConfig
from trainer.policy.observation import Observation

#: The held-out operator style that drives a handover prefix.
HANDOVER_STYLE = "searcher"
#: Range of the freeze's hold at hover, s.
FREEZE_HOLD_S = (2.0, 4.0)


class ShiftError(BppError):
    """A shift that the task cannot take (it has no presses to shift around)."""


@dataclass(frozen=True)
class ShiftPlan:
    """One episode's shift. `press`: presses the searcher makes (handover) or the press
    after whose release the hand freezes (freeze); `hold_s`: the freeze's hold, s;
    `drift`: whether the freeze drifts over a wrong button."""

    name: ShiftName
    press: int = 0
    hold_s: float = 0.0
    drift: bool = False

    def to_json(self) -> dict[str, Any]:
        return {"press": self.press, "hold_s": round(self.hold_s, 3), "drift": self.drift}


def plan_shift(name: ShiftName, seed: int) -> ShiftPlan:
    """The shift of episode `seed`: a pure function of (name, seed)."""
    if name == "none":
        return ShiftPlan("none")
    rng = np.random.default_rng([seed, 5_318])
    press = int(rng.integers(1, 3))
    if name == "handover":
        return ShiftPlan("handover", press=press)
    lo, hi = FREEZE_HOLD_S
    return ShiftPlan("freeze", press=press, hold_s=float(rng.uniform(lo, hi)), drift=seed % 2 == 1)


def check_task(name: ShiftName, spec: TaskSpec) -> None:
    """Raise ShiftError unless shift `name` applies to sim task `spec` (the tasks whose
    episodes are discrete steps, `sim.tasks.base.Shiftable`: the password tasks' presses,
    ingredient_insertion's insertions). Builds one episode's logic, no scene."""
    if name != "none" and not isinstance(spec.make(np.random.default_rng(0)), Shiftable):
        raise ShiftError(
            f"--shift {name} scripts an episode's steps, so it applies to the password and "
            f"ingredient tasks only, not {spec.name}; use --shift none"
        )


def _shiftable(env: SimEnv) -> Shiftable:
    ep = env.task_state
    assert isinstance(ep, Shiftable), "check_task admits only Shiftable tasks"
    return ep


class ShiftDriver:
    """Takes the controls from the policy while a scripted segment of the shift runs.

    Call `start(env, seed)` after `env.reset`, then `override(env, last_action)` before
    each control step: a `(4,)` action while the script runs (the policy must not act),
    None when the policy drives. `handback_ns` is when the last scripted segment ended
    (None until then; 0 for `none`)."""

    def __init__(self, name: ShiftName) -> None:
        self.name = name
        self.plan = ShiftPlan("none")
        self._script: Iterator[np.ndarray] | None = None
        self._fired = False
        self.scripted_steps = 0
        self.handback_ns: int | None = 0

    def start(self, env: SimEnv, seed: int) -> None:
        check_task(self.name, env.spec)
        self.plan = plan_shift(self.name, seed)
        self._rng = np.random.default_rng([seed, 5_319])
        self._fired = False
        self._script = None
        self.scripted_steps = 0
        self.handback_ns = 0 if self.name == "none" else None
        if self.name == "handover":
            ep = _shiftable(env)
            self._script = ep.step_script(env.data, self._rng, HANDOVER_STYLE, 0, self.plan.press)
            self._fired = True

    def override(self, env: SimEnv, last_action: np.ndarray) -> np.ndarray | None:
        """The scripted action for this control step, or None (the policy acts)."""
        if self.name == "freeze" and not self._fired:
            ep = _shiftable(env)
            if ep.steps_done() >= self.plan.press and ep.at_rest(env.data):
                self._script = ep.freeze_script(
                    env.data, self._rng, last_action, self.plan.hold_s, self.plan.drift
                )
                self._fired = True
        if self._script is None:
            return None
        action = next(self._script, None)
        if action is None:
            self._script = None
            self.handback_ns = env.t_ns
            return None
        self.scripted_steps += 1
        return np.asarray(action, np.float64)


class StateExpert:
    """A scripted expert that reads the steps done from the simulator (privileged) and does
    the remaining ones from wherever the hand is: the shifts' recoverability gate.

    It restarts its script whenever someone else drove the hand since its last chunk (a
    shift's scripted segment), so it never replays a stale plan. `act` returns `chunk`
    commands; the rollout executes all of them."""

    def __init__(self, env: SimEnv, config: PolicyConfig, chunk: int = 5) -> None:
        self.env, self.config, self.chunk = env, config, chunk
        self._script: Iterator[np.ndarray] | None = None
        self._last: np.ndarray | None = None

    def reset(self, seed: int = 0) -> None:
        self._rng = np.random.default_rng([seed, 5_320])
        self._script, self._last = None, None

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None:
        del obs_images, t_s

    def act(self, obs: Observation) -> np.ndarray:
        """(chunk, 4) float32: the next commands of a script from the current state (read
        from the simulator, not `obs`)."""
        del obs
        ep = _shiftable(self.env)
        driven = self._last is not None and not np.allclose(self.env.data.ctrl, self._last)
        if self._script is None or driven:
            n = ep.n_steps
            done = min(ep.steps_done(), n)
            self._script = ep.step_script(self.env.data, self._rng, "steady", done, n)
        out = []
        for _ in range(self.chunk):
            a = next(self._script, None)
            out.append(np.asarray(a if a is not None else self.env.data.ctrl, np.float64))
        self._last = out[-1].copy()
        return np.stack(out).astype(np.float32)
