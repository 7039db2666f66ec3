"""MuJoCo memory tasks with scripted experts, the closed-loop env and episode recording.

`sim.make_env(task, seed=..., image_size=...)` is the env API; `sim.TASKS` maps task names
to their specs; `bpp-sim` (sim/cli.py) records expert demos as ROS 2 MCAP episodes.

Importing the package only chooses the GL backend (`sim.gl`, which must happen before mujoco
loads); the env and the task registry load mujoco, so they are imported on first use
(`sim.TASKS`, `sim.make_env`): `bpp-sim --help` and the light modules (`sim.styles`) never
wait for the physics engine.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from sim import gl as _gl  # noqa: F401 - chooses the GL backend before mujoco loads

if TYPE_CHECKING:
    from sim.env import Observation, SimEnv, make_env
    from sim.tasks import TASKS

#: Lazily imported names -> the module that defines them.
_LAZY = {"Observation": "sim.env", "SimEnv": "sim.env", "make_env": "sim.env", "TASKS": "sim.tasks"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")


def list_tasks() -> list[str]:
    """Names of the sim tasks, sorted."""
    from sim.tasks import TASKS

    return sorted(TASKS)


__all__ = ["TASKS", "Observation", "SimEnv", "list_tasks", "make_env"]
