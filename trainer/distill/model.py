"""`PairClassifier`: (previous, current) frames per camera -> logit of P(YES).

One ResNet trunk per camera (the policy's encoder family, `trainer.policy.model.ResNet`), shared by
the previous and current frames; each frame's feature map is pooled to 2x2 and the head sees
[current, current - previous] of every camera, then an MLP gives one logit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor, nn

from trainer.data.frame_cache import resize_rgb
from trainer.policy.model import ResNet

POOL = 2
#: The largest detector bpp-distill builds and a detector.json may ask for: each bound is
#: checked before anything is allocated (a damaged config cannot ask for terabytes).
MAX_WIDTH = 512
MAX_CAMERAS = 16
MAX_PARAMETERS = 200_000_000


class PairClassifier(nn.Module):
    """(previous, current) frames per camera -> logit of YES.

    Inputs: `prev`, `cur`: (B, C, S, S, 3) uint8 for C cameras. Output: (B,) float logits.
    """

    def __init__(self, n_cams: int, backbone: str = "resnet10", width: int = 16) -> None:
        super().__init__()
        self.encoders = nn.ModuleList(ResNet(backbone, width) for _ in range(n_cams))
        self.pool = nn.AdaptiveAvgPool2d(POOL)
        feat = 8 * width * POOL * POOL
        self.head = nn.Sequential(
            nn.Linear(2 * feat * n_cams, 64), nn.ReLU(), nn.Dropout(0.1), nn.Linear(64, 1)
        )

    def forward(self, prev: Tensor, cur: Tensor) -> Tensor:
        B = cur.shape[0]
        parts = []
        for c, enc in enumerate(self.encoders):
            x = torch.cat([prev[:, c], cur[:, c]], 0).permute(0, 3, 1, 2).float()
            f = self.pool(enc(x.div(127.5).sub(1.0))).flatten(1)  # (2B, feat)
            fp, fc = f[:B], f[B:]
            parts += [fc, fc - fp]
        return self.head(torch.cat(parts, 1)).squeeze(1)


def prepare_frame(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3) uint8, as training saw its frames."""
    return resize_rgb(np.ascontiguousarray(rgb[..., :3]), size)


@dataclass(frozen=True)
class Footprint:
    """What a `PairClassifier` holds: parameters, bytes of their values and tensor count."""

    parameters: int
    nbytes: int
    tensors: int


def footprint(n_cams: int, backbone: str, width: int) -> Footprint:
    """The size of `PairClassifier(n_cams, backbone, width)`, counted on torch's meta device
    (shapes only, nothing allocated). Callers bound `width` and `n_cams` first."""
    with torch.device("meta"):
        sd = PairClassifier(n_cams, backbone, width).state_dict()
    return Footprint(
        sum(t.numel() for t in sd.values()),
        sum(t.numel() * t.element_size() for t in sd.values()),
        len(sd),
    )


def architecture_problem(n_cams: int, backbone: str, width: int) -> tuple[str, str] | None:
    """Why a detector of this architecture is refused: (the field, `cameras` or `width`, and
    a phrase naming the bound), else None. The sizes are bounded before anything is counted."""
    if not 1 <= n_cams <= MAX_CAMERAS:
        return "cameras", f"has {n_cams} cameras; a detector has 1 to {MAX_CAMERAS}"
    if not 1 <= width <= MAX_WIDTH:
        return "width", f"is {width}; it must be 1 to {MAX_WIDTH}"
    n = footprint(n_cams, backbone, width).parameters
    if n > MAX_PARAMETERS:
        return "width", (
            f"is {width}: {backbone} at width {width} on {n_cams} cameras has {n / 1e6:.0f}M "
            f"parameters, more than the {MAX_PARAMETERS // 1_000_000}M a detector may have"
        )
    return None
