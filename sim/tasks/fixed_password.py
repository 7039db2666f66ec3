"""fixed_password: enter 1112134 on a 3x3 grid of digit buttons shuffled per episode.

Oracle: one-hot of buttons pressed so far (7 classes, 0..6). No task vector.

`fixed_password_layout` is a control, not the paper's task: the same episodes (same
layout, password, expert and physics per seed) with the keypad layout handed over as the
task vector (where digits 1-4 sit, a 4x9 one-hot), so finding the digits needs no looking.
A policy that solves it and fails fixed_password fails at perception; one that fails both,
at imitating the seven presses.

Appearance options (`sim.appearance`, off by default: the paper's scene): `colour_caps`
paints each digit's cap its own colour and keeps the glyph; `keypad_camera` adds a fixed
camera framed on the keypad. Neither changes the layout shuffle, the password, the physics
or the expert.
"""

from __future__ import annotations

import numpy as np

from sim.tasks.base import TaskSpec, labeling_task
from sim.tasks.password import PasswordEpisode

PASSWORD = "1112134"
SPACING = 0.095
CENTRE = (0.0, 0.04)
#: Episode horizon, s (the expert's operators are told it).
HORIZON_S = 30.0


def make(rng: np.random.Generator) -> PasswordEpisode:
    digits = [str(d) for d in rng.permutation(np.arange(1, 10))]
    grid = np.array(
        [
            (CENTRE[0] + (c - 1) * SPACING, CENTRE[1] + (1 - r) * SPACING)
            for r in range(3)
            for c in range(3)
        ]
    )
    return PasswordEpisode(digits, grid, PASSWORD, np.zeros(0, np.float32), HORIZON_S)


#: The digits of the password, in the order of the control's task vector rows.
PASSWORD_DIGITS = "1234"


def layout_vector(labels: list[str]) -> np.ndarray:
    """`(36,) float32`: for each digit of PASSWORD_DIGITS, the one-hot of its keypad slot
    (row-major 3x3), given the slot labels of an episode."""
    v = np.zeros((len(PASSWORD_DIGITS), len(labels)), np.float32)
    for i, d in enumerate(PASSWORD_DIGITS):
        v[i, labels.index(d)] = 1.0
    return v.reshape(-1)


def make_layout(rng: np.random.Generator) -> PasswordEpisode:
    """The fixed_password episode of `rng`, its layout as the task vector (the control)."""
    ep = make(rng)
    ep.task_vector = layout_vector(ep.labels)
    return ep


SPEC = TaskSpec(
    task=labeling_task("fixed_password"),
    horizon_s=HORIZON_S,
    oracle_dim=7,
    task_vector_dim=0,
    summary="enter 1112134 on a shuffled 3x3 keypad",
    make=make,
)

CONTROL_SPEC = TaskSpec(
    task=labeling_task("fixed_password_layout"),
    horizon_s=HORIZON_S,
    oracle_dim=7,
    task_vector_dim=4 * 9,
    summary="control, not the paper's task: fixed_password with the layout as task vector",
    make=make_layout,
)
