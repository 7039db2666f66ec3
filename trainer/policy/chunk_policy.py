"""What drives a policy chunk by chunk, apart from the simulator: the `ChunkPolicy` protocol,
`PolicyWrapper` for policies that drive through a trained one, and the JPEG round trip of
policy frames (shared by `trainer.evaluation.rollout` and the robot runtime
`trainer.evaluation.runtime`, which must not import MuJoCo)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Protocol

import cv2
import numpy as np

from data_schemas.images import encode_jpeg
from trainer.policy.loaded import LoadedPolicy, PolicyConfig
from trainer.policy.observation import Observation


class ChunkPolicy(Protocol):
    """What a rollout drives: `trainer.policy.loaded.LoadedPolicy`, or the expert and handover
    policies of `trainer.evaluation.probes` that share its interface."""

    @property
    def config(self) -> PolicyConfig: ...

    def reset(self, seed: int = 0) -> None: ...

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None: ...

    def act(self, obs: Observation) -> np.ndarray:
        """The next action chunk, `(chunk, action_dim) float32`."""
        ...


class PolicyWrapper:
    """A `ChunkPolicy` around the trained policy `learned`: its config, and `reset` and
    `observe` passed on to it. A subclass gives `act` (and extends `reset`) with what it
    adds: recording features, handing over from a scripted expert."""

    def __init__(self, learned: LoadedPolicy) -> None:
        self.learned = learned
        self.config: PolicyConfig = learned.config

    def reset(self, seed: int = 0) -> None:
        self.learned.reset(seed)

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None:
        self.learned.observe(obs_images, t_s)

    def act(self, obs: Observation) -> np.ndarray:
        return self.learned.act(obs)


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """`img` `(H, W, 3) uint8` RGB as a decoder sees it after JPEG at `quality`."""
    if quality <= 0:
        return img
    buf = np.frombuffer(encode_jpeg(img, quality), np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("JPEG round trip failed")
    return np.ascontiguousarray(bgr[..., ::-1])
