"""The choices and defaults of `bpp-eval`'s flags, apart from the modules that use them.

`bpp-eval --help` lists these without importing torch, MuJoCo or the detectors: the modules
that act on them (`trainer.evaluation.online_detectors`, `trainer.evaluation.shifts`,
`trainer.evaluation.rollout`, `trainer.evaluation.evaluate`) import them from here, so each
is still defined once.
"""

from __future__ import annotations

from typing import Literal, get_args

#: The online keyframe detectors (`trainer.evaluation.online_detectors`).
DetectorName = Literal["stub", "vlm"]
DETECTOR_NAMES: tuple[DetectorName, ...] = get_args(DetectorName)

#: Shifted evaluations (`trainer.evaluation.shifts`).
ShiftName = Literal["none", "handover", "freeze"]
SHIFTS: tuple[ShiftName, ...] = get_args(ShiftName)

#: Seeds of evaluation episodes start here by default, far from demo seeds (0, 1, ...).
DEFAULT_SEED = 100_000

#: Default open-loop steps per chunk: None, the whole chunk (50 steps = 1 s at 50 Hz).
#: Measured on variable_password (the small preset, 8000 steps, 50 held-out episodes): the
#: oracle succeeded 0.96 [0.87, 0.99] executing whole chunks against 0.58 [0.44, 0.71] re-planning
#: every 20 steps. Without velocity in proprio, a re-plan at the bottom of a press or
#: halfway up re-samples the phase ("hold longer", "press again") and the button registers
#: a second press; a whole chunk carries the press through.
DEFAULT_EXECUTE_STEPS: int | None = None

#: `--offline`: sample times scored by default (evenly spread over all the episodes' samples).
DEFAULT_OFFLINE_SAMPLES = 512
#: `--offline`: a sample within this many seconds of a keyframe counts as "near" it.
DEFAULT_KEYFRAME_WINDOW_S = 1.0
