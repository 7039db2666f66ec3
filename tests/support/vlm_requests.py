"""Sample `VlmRequest`s with real JPEG frames, for driving backends against the fakes."""

from __future__ import annotations

import numpy as np

from data_schemas.images import encode_jpeg
from labeler.vlm.base import ImagePart, Role, VlmRequest
from tests.support.vlm_servers import YES_MARKER


def jpeg(seed: int, size: int = 32) -> bytes:
    """A distinct small JPEG: (size, size, 3) uint8 noise from `seed`."""
    rgb = np.random.default_rng(seed).integers(0, 256, (size, size, 3), dtype=np.uint8)
    return encode_jpeg(rgb, quality=80)


def sample_request(yes: bool = False, seed: int = 0, strict: bool = False) -> VlmRequest:
    """Previous and current frames of two cameras; the fakes answer YES iff `yes`."""
    prompt = "Is the drawer open in the current observation? Answer YES or NO."
    if yes:
        prompt += f" {YES_MARKER}"
    views: list[tuple[str, Role, int]] = [
        ("/cam_wrist/image/compressed", "previous", 1_000_000_000),
        ("/cam_wrist/image/compressed", "current", 2_000_000_000),
        ("/cam_top/image/compressed", "previous", 1_000_000_000),
        ("/cam_top/image/compressed", "current", 2_000_000_000),
    ]
    images = tuple(
        ImagePart(camera=cam, role=role, jpeg=jpeg(seed * 10 + i), t_ns=t)
        for i, (cam, role, t) in enumerate(views)
    )
    return VlmRequest(
        prompt=prompt, images=images, episode_key=f"ep{seed}", t_ns=2_000_000_000, strict=strict
    )
