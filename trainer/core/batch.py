"""What the policy network reads: `PolicyInput` (an observation with its history) and
`Batch` (a training batch: a `PolicyInput` plus the demo's actions).

TypedDicts rather than dataclasses because a batch is handled as a bag of tensors (moved to
the device and checked for non-finite values key by key) and DDP passes it through
`forward` unchanged; the keys are still checked by mypy wherever a batch is built or read.

Shapes (B samples, C cameras, U_c distinct frames of camera c, T history slots, K keyframe
slots, D proprio dims, V task-vector dims, Do oracle dims, A action dims, L chunk length).
"""

from __future__ import annotations

from typing import Final, Literal, TypedDict

import torch
from torch import Tensor


class PolicyInput(TypedDict):
    """One observation (and its history) per sample, as `Policy.observation` reads it."""

    #: Per camera, (U_c, S, S, 3) uint8: each distinct frame of the batch once.
    frames: list[Tensor]
    #: (B, C) int64 indices into `frames[c]`: the current frame.
    cur: Tensor
    #: (B, T, C) int64 indices of the naive window's frames; (B, T) bool, False = padding.
    hist: Tensor
    hist_valid: Tensor
    #: (B, K, C) int64 indices of the latency-masked keyframes; (B, K) bool, False = padding.
    kf: Tensor
    kf_valid: Tensor
    #: (B, D) float32, normalized.
    proprio: Tensor
    #: (B, V) float32 task vector (V may be 0).
    task: Tensor
    #: (B, Do) float32 privileged task state (Do is 0 but for `oracle`).
    oracle: Tensor


class Batch(PolicyInput):
    """A training batch: the observation plus what the denoiser learns to produce."""

    #: (B, L, A) float32 normalized actions from the sample time on; (B, L) bool, False
    #: past the episode's last action.
    actions: Tensor
    action_mask: Tensor
    #: (B, T, A) float32 normalized actions at the window times (PTP's auxiliary targets).
    past_actions: Tensor


FloatKey = Literal["proprio", "actions", "task", "oracle", "past_actions"]
#: The float tensors of a `Batch` (checked for NaN/inf before a step).
FLOAT_KEYS: Final[tuple[FloatKey, ...]] = ("proprio", "actions", "task", "oracle", "past_actions")


def to_device(batch: Batch, device: torch.device) -> Batch:
    """`batch` with every tensor on `device` (copies are non-blocking from pinned memory)."""

    def mv(t: Tensor) -> Tensor:
        return t.to(device, non_blocking=True)

    return Batch(
        frames=[mv(f) for f in batch["frames"]],
        cur=mv(batch["cur"]),
        hist=mv(batch["hist"]),
        hist_valid=mv(batch["hist_valid"]),
        kf=mv(batch["kf"]),
        kf_valid=mv(batch["kf_valid"]),
        proprio=mv(batch["proprio"]),
        task=mv(batch["task"]),
        oracle=mv(batch["oracle"]),
        actions=mv(batch["actions"]),
        action_mask=mv(batch["action_mask"]),
        past_actions=mv(batch["past_actions"]),
    )
