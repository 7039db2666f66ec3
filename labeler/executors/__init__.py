"""Executors: where the episodes of a run are labeled.

"local" runs the engine in this process; "ray" spreads episodes over a Ray cluster with one
global request budget (see `labeler.executors.ray_exec`). Ray is imported only when chosen.
"""

from __future__ import annotations

from typing import Literal

ExecutorName = Literal["local", "ray"]
EXECUTORS: tuple[ExecutorName, ...] = ("local", "ray")
