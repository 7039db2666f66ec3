"""What drives a policy chunk by chunk, apart from the simulator: the `ChunkPolicy` protocol
and the JPEG round trip of policy frames (shared by `trainer.rollout` and the robot runtime
`trainer.runtime`, which must not import MuJoCo)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Protocol

import cv2
import numpy as np

from data_schemas.images import encode_jpeg
from trainer.policy import PolicyConfig


class ChunkPolicy(Protocol):
    """What a rollout drives: `trainer.policy.LoadedPolicy`, or `trainer.probes`' expert
    and handover policies that share its interface."""

    @property
    def config(self) -> PolicyConfig: ...

    def reset(self, seed: int = 0) -> None: ...

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None: ...

    def act(
        self,
        obs_images: Mapping[str, np.ndarray],
        proprio: Sequence[float] | np.ndarray,
        task_vector: Sequence[float] | np.ndarray | None = None,
        keyframe_images: Sequence[Mapping[str, np.ndarray]] = (),
        oracle: Sequence[float] | np.ndarray | None = None,
        t_s: float | None = None,
    ) -> np.ndarray: ...


def jpeg_roundtrip(img: np.ndarray, quality: int) -> np.ndarray:
    """`img` `(H, W, 3) uint8` RGB as a decoder sees it after JPEG at `quality`."""
    if quality <= 0:
        return img
    buf = np.frombuffer(encode_jpeg(img, quality), np.uint8)
    bgr = cv2.imdecode(buf, cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("JPEG round trip failed")
    return np.ascontiguousarray(bgr[..., ::-1])
