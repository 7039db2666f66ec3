"""Save one top and one wrist frame per task as PNGs (for the README and for review).

`python -m sim.snapshots docs/` writes `docs/sim_<task>_top.png` and `..._wrist.png` at 256 px,
each taken at a telling moment of an expert episode: a drawer open, a button down, a lemon
held over the bowl.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from pathlib import Path

import cv2

import sim
from sim.env import CAMERA_TOPICS, Observation, SimEnv

#: When to take the picture: the first camera tick where this holds (after a short delay);
#: a task not named here is pictured once its keyframe signal is on.
MOMENTS: dict[str, Callable[[SimEnv, Observation], bool]] = {
    "ingredient_insertion": lambda env, obs: (
        env.task_state.grasper.held is not None  # type: ignore[attr-defined]
        and env.task_state.over_bowl(env.data)  # type: ignore[attr-defined]
    ),
}
#: Seconds after that moment (0 for a task not named).
DELAY_S = {
    "drawer_search": 1.0,
    "fixed_password": 0.2,
    "variable_password": 0.2,
}


def _signal_on(env: SimEnv, obs: Observation) -> bool:
    return obs.signals[env.spec.signal]


def save_snapshots(out_dir: Path, size: int = 256, seed: int = 0) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for task in sim.list_tasks():
        env = sim.make_env(task, seed=seed, image_size=size)
        obs = env.reset()
        policy = env.expert()
        since = None
        moment, delay_s = MOMENTS.get(task, _signal_on), DELAY_S.get(task, 0.0)
        while not env.done:
            obs = env.step(policy(obs))
            if since is None and moment(env, obs):
                since = obs.t_ns
            if since is not None and obs.new_frames and obs.t_ns - since >= delay_s * 1e9:
                break
        for cam, topic in CAMERA_TOPICS.items():
            p = out_dir / f"sim_{task}_{cam}.png"
            cv2.imwrite(str(p), cv2.cvtColor(obs.images[topic], cv2.COLOR_RGB2BGR))
            paths.append(p)
        env.close()
    return paths


if __name__ == "__main__":
    for p in save_snapshots(Path(sys.argv[1] if len(sys.argv) > 1 else "docs")):
        print(p)
