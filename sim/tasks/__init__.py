"""The sim task registry: name -> `TaskSpec` (one module per task). Each spec extends the
built-in labeling task of its name (`data_schemas.tasks`, `sim=True`), so name, signal, rate
and cameras are stated once; a new sim task is its module plus one line here."""

from __future__ import annotations

from sim.tasks import drawer_search, fixed_password, ingredient_insertion, variable_password
from sim.tasks.base import TaskSpec

TASKS: dict[str, TaskSpec] = {
    s.name: s
    for s in (
        drawer_search.SPEC,
        fixed_password.SPEC,
        fixed_password.CONTROL_SPEC,
        variable_password.SPEC,
        ingredient_insertion.SPEC,
        ingredient_insertion.EASY_SPEC,
    )
}
