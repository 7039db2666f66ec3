"""Image encoders taken from another run, optionally frozen (the paper's Table 3 ablation).

The paper's multi-stage recipe trains the encoder on current observations, then freezes it
for the history policy; its appendix finds that this degrades history conditioning.
`--init-encoder RUN --freeze-encoder` reproduces that: the per-camera ResNets are copied
from RUN's inference (EMA) weights and kept fixed, while the projection into the
transformer and the decoder train as usual.
"""

from __future__ import annotations

from pathlib import Path

import torch
from torch import nn

from data_schemas.errors import BppError
from data_schemas.records import RecordError
from trainer.core.checkpoint import INDEX, load_checkpoint
from trainer.core.config import TrainConfig

#: Config fields that decide the encoders' shapes and what their inputs look like.
_MUST_MATCH = ("backbone", "encoder_width", "image_size")


class EncoderInitError(BppError):
    """The run named by --init-encoder cannot provide this run's encoders."""


def encoder_weights(
    src: Path, cfg: TrainConfig, cameras: tuple[str, ...]
) -> dict[str, torch.Tensor]:
    """The `encoders.*` tensors of run `src`'s EMA weights, checked against `cfg`/`cameras`.

    Raises EncoderInitError naming the run and the mismatch (architecture, resolution or
    camera order), since loading them anyway would silently mean other features."""
    ck = load_checkpoint(src, kinds=("ema",))
    try:
        src_cfg = TrainConfig.from_json(ck.meta.get("config"), f"{src / INDEX}: config")
    except RecordError as e:
        raise EncoderInitError(str(e)) from None
    for name in _MUST_MATCH:
        a, b = getattr(src_cfg, name), getattr(cfg, name)
        if a != b:
            raise EncoderInitError(
                f"{src}: its {name} is {a!r} but this run's is {b!r}; "
                f"pass --{name.replace('_', '-')} {a} or use a matching run"
            )
    src_cams = tuple(ck.meta.get("cameras") or ())
    if src_cams != cameras:
        raise EncoderInitError(
            f"{src}: trained on cameras {list(src_cams)} but this run uses {list(cameras)}; "
            "pass the same --cameras"
        )
    return {k: v for k, v in ck.ema.items() if k.startswith("encoders.")}


def apply_encoder_init(model: nn.Module, cfg: TrainConfig, cameras: tuple[str, ...]) -> None:
    """Load `cfg.encoder_init`'s encoders into `model` and freeze them if asked."""
    if cfg.encoder_init:
        weights = encoder_weights(Path(cfg.encoder_init), cfg, cameras)
        missing, unexpected = model.load_state_dict(weights, strict=False)
        if unexpected or any(k.startswith("encoders.") for k in missing):
            raise EncoderInitError(f"{cfg.encoder_init}: its encoder tensors do not fit")
    if cfg.freeze_encoder:
        for p in model.get_submodule("encoders").parameters():
            p.requires_grad_(False)


def trainable(model: nn.Module) -> list[nn.Parameter]:
    """The parameters the optimizer updates (frozen encoders excluded)."""
    return [p for p in model.parameters() if p.requires_grad]
