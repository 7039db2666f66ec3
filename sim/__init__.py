"""MuJoCo memory tasks with scripted experts, the closed-loop env and episode recording.

`sim.make_env(task, seed=..., image_size=...)` is the env API; `sim.TASKS` maps task names
to their specs; `bpp-sim` (sim/cli.py) records expert demos as ROS 2 MCAP episodes.
"""

from __future__ import annotations

from sim import render as _render  # noqa: F401 - chooses the GL backend before mujoco loads
from sim.env import Observation, SimEnv, make_env
from sim.tasks import TASKS


def list_tasks() -> list[str]:
    """Names of the sim tasks, sorted."""
    return sorted(TASKS)


__all__ = ["TASKS", "Observation", "SimEnv", "list_tasks", "make_env"]
