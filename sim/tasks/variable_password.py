"""variable_password: enter a random 4-digit password on buttons 1-3 in a fixed row.

The password (at least one repeated digit) is given as a 4x3 one-hot task vector, flattened
to `(12,) float32` (row i is digit i's one-hot over 1..3). Oracle: one-hot of presses so far
(4 classes, 0..3).

Appearance options (`sim.appearance`, off by default): `colour_caps` and `keypad_camera`,
as for fixed_password; they change only what the cameras show.
"""

from __future__ import annotations

import numpy as np

from sim.tasks.base import TaskSpec, labeling_task
from sim.tasks.password import PasswordEpisode

LENGTH = 4
BUTTON_XS = (-0.11, 0.0, 0.11)
BUTTON_Y = 0.05
#: Episode horizon, s (the expert's operators are told it).
HORIZON_S = 20.0


def password_vector(password: str) -> np.ndarray:
    """`(12,) float32`: the 4x3 one-hot of `password` (digits 1..3), row-major."""
    v = np.zeros((LENGTH, 3), np.float32)
    for i, d in enumerate(password):
        v[i, int(d) - 1] = 1.0
    return v.reshape(-1)


def make(rng: np.random.Generator) -> PasswordEpisode:
    while True:  # four digits out of three always repeat; the loop states the rule
        password = "".join(str(d) for d in rng.integers(1, 4, LENGTH))
        if len(set(password)) < LENGTH:
            break
    pos = np.array([(x, BUTTON_Y) for x in BUTTON_XS])
    return PasswordEpisode(
        ["1", "2", "3"], pos, password, password_vector(password), horizon_s=HORIZON_S
    )


SPEC = TaskSpec(
    task=labeling_task("variable_password"),
    horizon_s=HORIZON_S,
    oracle_dim=4,
    task_vector_dim=12,
    summary="enter the 4-digit password given as a one-hot task vector on buttons 1-3",
    make=make,
)
