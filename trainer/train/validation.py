"""Open-loop chunk error on held-out demos: the policy's sampled chunk against the demo's.

A falling training loss said little here (it fell 0.042 -> 0.023 while the policy's button
choice stayed at chance); the error of chunks sampled the way inference samples them, on
episodes the run never trained on, is the closer offline signal. Logged to metrics.jsonl
at each checkpoint as `{"kind": "val", "val_chunk_mae": ..., "val_chunk_mae_std": ...}`.
"""

from __future__ import annotations

import copy

import numpy as np
import torch

from trainer.core.batch import to_device
from trainer.data.dataset import TrainingDataset
from trainer.policy.diffusion import Diffusion, Ema
from trainer.policy.model import Policy

#: Held-out samples per evaluation (evenly spread over the held-out set).
VAL_SAMPLES = 64


def ema_copy(model: Policy, ema: Ema) -> Policy:
    """A copy of `model` carrying the EMA weights, in eval mode (the model is untouched)."""
    m = copy.deepcopy(model)
    m.load_state_dict(ema.shadow)
    return m.eval()


@torch.no_grad()
def chunk_error(
    model: Policy,
    diffusion: Diffusion,
    ds: TrainingDataset,
    steps: int,
    device: torch.device,
    n: int = VAL_SAMPLES,
    seed: int = 0,
) -> dict[str, float]:
    """Mean absolute error of DDIM-sampled chunks against the demos' chunks.

    `val_chunk_mae`: in the action stream's units (m for the sim tasks), averaged over
    action dims and the unmasked chunk steps; `val_chunk_mae_std`: the same in action
    standard deviations. Sampling noise is seeded, so runs compare like for like.
    """
    idx = np.unique(np.linspace(0, len(ds) - 1, min(n, len(ds))).round().astype(int))
    batch = to_device(ds.collate([ds[int(i)] for i in idx]), device)
    memory, pad, cond = model.observation(batch)
    target, mask = batch["actions"], batch["action_mask"]
    B, L, A = target.shape
    n_past = model.n_past
    x = diffusion.sample(
        lambda xk, k: model.denoise(xk, k, memory, pad, cond),
        (B, n_past + L, A),
        steps,
        torch.Generator().manual_seed(seed),
        device,
    )[:, n_past:]
    err = (x - target).abs() * mask[..., None]
    count = float(mask.sum()) * A
    std = torch.tensor(ds.stats.action_std, dtype=err.dtype, device=err.device)
    return {
        "val_chunk_mae": float((err * std).sum()) / max(count, 1.0),
        "val_chunk_mae_std": float(err.sum()) / max(count, 1.0),
    }
