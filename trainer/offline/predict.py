"""Sampled chunks on recorded samples, with and without the policy's memory.

`predict_chunks` samples the policy's chunk for each chosen sample of a `TrainingDataset`
the way inference samples it (DDIM, the run's `inference_steps`, x0 clamped), once with
the sample's full input and once with its memory blanked (`blank_memory`), from the same
noise: the difference between the two is what the memory changed, nothing else. Noise is
drawn per batch of `BATCH` samples from a generator seeded by (seed, batch index), so the
same seed, samples and run give the same numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from trainer.core.batch import Batch, to_device
from trainer.core.config import HistoryPad, MethodNeeds
from trainer.data.dataset import TrainingDataset
from trainer.policy.diffusion import Diffusion
from trainer.policy.model import Policy

#: Samples per forward pass.
BATCH = 32


def memory_removed(needs: MethodNeeds) -> str:
    """What `blank_memory` takes away for a method: "keyframes" (bpp), "history window"
    (naive, ptp) or "nothing" (current and oracle read no memory of the episode)."""
    if needs.keyframes:
        return "keyframes"
    if needs.window:
        return "history window"
    return "nothing"


def blank_memory(batch: Batch, needs: MethodNeeds, history_pad: HistoryPad) -> Batch:
    """`batch` as the policy sees an episode's start, where it has no memory yet: no
    keyframe (every keyframe slot padding, as before the first one is detected) and a
    history window showing only the current frame (`replicate` runs; `mask` runs see
    every slot masked, as they were trained to at the start). Frames and the other
    inputs are shared with `batch`, not copied."""
    out = Batch(**batch)
    if needs.keyframes:
        out["kf_valid"] = torch.zeros_like(batch["kf_valid"])
        out["kf"] = torch.zeros_like(batch["kf"])
    if needs.window:
        if history_pad == "mask":
            out["hist_valid"] = torch.zeros_like(batch["hist_valid"])
            out["hist"] = torch.zeros_like(batch["hist"])
        else:
            out["hist"] = batch["cur"][:, None, :].expand_as(batch["hist"]).clone()
    return out


def memory_present(batch: Batch, blanked: Batch) -> np.ndarray:
    """(B,) bool: samples whose memory input `blank_memory` changed (a keyframe was
    visible, or a window slot showed another frame than the current one)."""

    def changed(ix: str, valid: str) -> torch.Tensor:
        v = batch[valid]  # type: ignore[literal-required]
        moved = (batch[ix] != blanked[ix]).any(-1) & v  # type: ignore[literal-required]
        return (v != blanked[valid]).any(1) | moved.any(1)  # type: ignore[literal-required]

    return (changed("kf", "kf_valid") | changed("hist", "hist_valid")).cpu().numpy()


@dataclass(frozen=True)
class Chunks:
    """Chunks of N samples, (N, L, A) float32 normalized (z-scored by the run's stats).

    `pred`: sampled with the full input; `blanked`: from the same noise with the memory
    blanked; `target`: the recorded chunk (padded with the last action past the episode's
    end); `mask`: (N, L) bool, False on that padding; `memory`: (N,) bool, the samples
    whose memory blanking changed."""

    pred: np.ndarray
    blanked: np.ndarray
    target: np.ndarray
    mask: np.ndarray
    memory: np.ndarray


def _denoiser(model: Policy, inp: Batch) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The sampler's `model_fn(x_k, k)` for the observations of `inp`."""
    memory, pad, cond = model.observation(inp)
    return lambda x, k: model.denoise(x, k, memory, pad, cond)


def _generator(seed: int, batch: int) -> torch.Generator:
    return torch.Generator().manual_seed(int(np.random.default_rng([seed, batch]).integers(2**62)))


@torch.no_grad()
def predict_chunks(
    model: Policy,
    diffusion: Diffusion,
    ds: TrainingDataset,
    indices: np.ndarray,
    steps: int,
    seed: int,
    device: torch.device,
) -> Chunks:
    """Sampled chunks for samples `indices` (N,) of `ds` with `steps` DDIM steps."""
    needs, pad = ds.cfg.needs, ds.cfg.history_pad
    n_past = model.n_past  # PTP samples its past actions too; only the chunk is scored
    parts: dict[str, list[np.ndarray]] = {k: [] for k in ("pred", "blanked", "target", "mask")}
    memory: list[np.ndarray] = []
    for b, start in enumerate(range(0, len(indices), BATCH)):
        items = [ds[int(i)] for i in indices[start : start + BATCH]]
        batch = to_device(ds.collate(items), device)
        blank = blank_memory(batch, needs, pad)
        target = batch["actions"]
        shape = (target.shape[0], n_past + target.shape[1], target.shape[2])
        for name, inp in (("pred", batch), ("blanked", blank)):
            fn = _denoiser(model, inp)
            x = diffusion.sample(fn, shape, steps, _generator(seed, b), device)[:, n_past:]
            parts[name].append(x.float().cpu().numpy())
        parts["target"].append(target.float().cpu().numpy())
        parts["mask"].append(batch["action_mask"].cpu().numpy())
        memory.append(memory_present(batch, blank))
    cat = {k: np.concatenate(v) for k, v in parts.items()}
    return Chunks(
        pred=cat["pred"],
        blanked=cat["blanked"],
        target=cat["target"],
        mask=cat["mask"].astype(bool),
        memory=np.concatenate(memory),
    )
