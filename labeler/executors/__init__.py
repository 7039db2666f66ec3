"""Executors: where the episodes of a run are labeled; the registry of `base.Executor`s.

"local" runs the engine in this process; "ray" spreads episodes over a Ray cluster with one
global request budget (see `labeler.executors.ray_exec`). Ray is imported only when chosen.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from labeler.executors.base import ExecutorName

if TYPE_CHECKING:
    from labeler.executors.base import Executed, Executor, ExecutorJob, Items


def _local(job: ExecutorJob, items: Items) -> Executed:
    from labeler.executors.local import execute

    return execute(job, items)


def _ray(job: ExecutorJob, items: Items) -> Executed:
    from labeler.executors.ray_exec import execute

    return execute(job, items)


EXECUTORS: dict[ExecutorName, Executor] = {"local": _local, "ray": _ray}
