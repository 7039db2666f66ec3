"""The task registry: name -> `TaskSpec` (one module per task)."""

from __future__ import annotations

from sim.tasks import drawer_search, fixed_password, ingredient_insertion, variable_password
from sim.tasks.base import TaskSpec

TASKS: dict[str, TaskSpec] = {
    s.name: s
    for s in (
        drawer_search.SPEC,
        fixed_password.SPEC,
        variable_password.SPEC,
        ingredient_insertion.SPEC,
    )
}
