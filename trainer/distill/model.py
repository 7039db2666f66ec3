"""`PairClassifier`: (previous, current) frames per camera -> logit of P(YES).

One ResNet trunk per camera (the policy's encoder family, `trainer.model.ResNet`), shared by
the previous and current frames; each frame's feature map is pooled to 2x2 and the head sees
[current, current - previous] of every camera, then an MLP gives one logit.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor, nn

from trainer.frame_cache import resize_rgb
from trainer.model import ResNet

POOL = 2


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
