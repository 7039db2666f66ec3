"""The policy network encodes each distinct real frame once and never padding."""

from __future__ import annotations

import torch

from trainer.config import make_config
from trainer.dataset import Stats
from trainer.model import Policy, feature_side


def _stats(K: int) -> Stats:
    return Stats(
        action_mean=(0.0,) * 3,
        action_std=(1.0,) * 3,
        proprio_mean=(0.0,) * 2,
        proprio_std=(1.0,) * 2,
        task_dim=0,
        oracle_dim=0,
        max_keyframes=K,
        history_len=0,
        history_horizon_s=4.0,
        history_stride_s=1.0,
        control_rate_hz=50.0,
        obs_rate_hz=15.0,
    )


def test_only_distinct_real_frames_reach_the_encoder():
    cfg = make_config(
        "small",
        method="bpp",
        image_size=32,
        chunk=4,
        encoder_width=8,
        d_model=32,
        n_layers=1,
        n_heads=2,
    )
    m = Policy(cfg, _stats(3), n_cams=1)
    seen = []
    m.encoders[0].register_forward_hook(lambda mod, inp, out: seen.append(inp[0].shape[0]))
    B = 4
    batch = {
        # 2 distinct current frames + 1 keyframe shared by two samples.
        "frames": [torch.zeros(3, 32, 32, 3, dtype=torch.uint8)],
        "cur": torch.tensor([[0], [1], [0], [1]]),
        "kf": torch.tensor([[[2], [0], [0]], [[2], [0], [0]], [[0], [0], [0]], [[0], [0], [0]]]),
        "kf_valid": torch.tensor([[1, 0, 0], [1, 0, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.bool),
        "proprio": torch.zeros(B, 2),
        "task": torch.zeros(B, 0),
        "oracle": torch.zeros(B, 0),
    }
    eps, past = m(batch, torch.randn(B, 4, 3), torch.randint(0, 100, (B,)))
    assert seen == [3] and eps.shape == (B, 4, 3) and past is None
    memory, pad, _ = m.observation(batch)
    hw = feature_side(32) ** 2
    assert memory.shape == (B, 1 + hw + 3 * hw, 32)
    # Padding slots are hidden from attention: sample 2 sees no keyframe tokens.
    assert pad[2, 1 + hw :].all() and not pad[0, 1 + hw : 1 + 2 * hw].any()
