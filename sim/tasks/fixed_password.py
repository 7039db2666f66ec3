"""fixed_password: enter 1112134 on a 3x3 grid of digit buttons shuffled per episode.

Oracle: one-hot of buttons pressed so far (7 classes, 0..6). No task vector.

Appearance options (`sim.appearance`, off by default: the paper's scene): `colour_caps`
paints each digit's cap its own colour and keeps the glyph; `keypad_camera` adds a fixed
camera framed on the keypad. Neither changes the layout shuffle, the password, the physics
or the expert.
"""

from __future__ import annotations

import numpy as np

from sim.tasks.base import TaskSpec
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


SPEC = TaskSpec(
    name="fixed_password",
    signal="button_pressed",
    horizon_s=HORIZON_S,
    oracle_dim=7,
    task_vector_dim=0,
    summary="enter 1112134 on a shuffled 3x3 keypad",
    make=make,
)
