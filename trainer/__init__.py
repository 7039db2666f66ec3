"""Training BPP and its baselines (`bpp-train`), and the API for using a trained run.

Wings, each importing only those below it (tests/test_layers.py): `core` (settings,
records, checkpoints), `data` (episodes to samples), `policy` (the network, its sampler,
a loaded policy), `train` (the loop and its run folder) beside `evaluation` (rollouts,
shifts, online detectors, probes, the robot runtime) and `distill` (the distilled
keyframe detector), then `offline`; the commands (`cli`, `eval_cli`, `distill_cli`) sit
directly here.

`import trainer` stays cheap: torch loads only when a name below is first used.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from trainer.evaluation.online_detectors import DetectorSettings
    from trainer.evaluation.runtime import RobotObservation, Runtime
    from trainer.policy.loaded import LoadedPolicy, PolicyConfig, load_policy
    from trainer.policy.observation import Observation

#: The public names and the modules that define them.
_API = {
    "LoadedPolicy": "trainer.policy.loaded",
    "PolicyConfig": "trainer.policy.loaded",
    "load_policy": "trainer.policy.loaded",
    "Observation": "trainer.policy.observation",
    "Runtime": "trainer.evaluation.runtime",
    "RobotObservation": "trainer.evaluation.runtime",
    "DetectorSettings": "trainer.evaluation.online_detectors",
}
__all__ = [
    "DetectorSettings",
    "LoadedPolicy",
    "Observation",
    "PolicyConfig",
    "RobotObservation",
    "Runtime",
    "load_policy",
]


def __getattr__(name: str) -> Any:
    if name in _API:
        return getattr(import_module(_API[name]), name)
    raise AttributeError(f"module 'trainer' has no attribute {name!r}")
