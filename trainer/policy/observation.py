"""What a policy plans from: the `Observation` record that every `act` takes.

A leaf module, so that the trained policy (`trainer.policy.loaded`), the rollout's `ChunkPolicy`
protocol and the robot runtime share one record without importing each other.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

#: A 1-D vector as a caller has it: a list of floats or a `(D,)` array.
Vector = Sequence[float] | np.ndarray


@dataclass(frozen=True)
class Observation:
    """The inputs of one planning call (`act`).

    images: camera topic -> `(H, W, 3) uint8` RGB, the current frame of each of the
    policy's cameras (`config.cameras`; any size, resized as in training).
    proprio: `(proprio_dim,)` joint positions, in the units of the training data.
    task_vector: `(task_dim,)`, or None for runs without one.
    keyframe_images: every keyframe detected so far, oldest first, each camera topic ->
    `(H, W, 3) uint8` (no latency mask at inference; beyond the trained maximum only the
    first ones are used).
    oracle: `(oracle_dim,)` privileged task state (one-hot), for oracle policies only.
    t_s: seconds since the policy's `reset`, never decreasing; None: one camera period
    after the previous call (history policies need the real time).
    """

    images: Mapping[str, np.ndarray]
    proprio: Vector
    task_vector: Vector | None = None
    keyframe_images: Sequence[Mapping[str, np.ndarray]] = ()
    oracle: Vector | None = None
    t_s: float | None = None
