"""`DistillConfig`, the distilled detector's training settings, apart from the trainer that
uses them (`trainer.distill.train` imports torch): `bpp-distill --help` is generated from
these fields without importing it.

Each field's `#:` comment is its `bpp-distill` help (`data_schemas.cli_flags`), the
default added in words; its metadata the flag's metavar and the range the command checks
before training.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from data_schemas.cli_flags import as_flag
from trainer.core.config import Backbone

#: The one error of the sizes that must be positive, as bpp-distill has always worded it.
POSITIVE = "--steps, --batch-size and --width must be positive"
#: Likewise for the sampling settings.
SAMPLING = "--val-fraction must be in [0, 1) and --reviewed-weight positive"


@dataclass(frozen=True)
class DistillConfig:
    """`bpp-distill` settings."""

    #: training steps
    steps: int = field(default=400, metadata=as_flag("N", ge=1, error=POSITIVE))
    #: square input side, px, 16-512
    image_size: int = field(default=64, metadata=as_flag("PX", ge=16, le=512))
    #: samples per step
    batch_size: int = field(default=32, metadata=as_flag("N", ge=1, error=POSITIVE))
    #: peak learning rate of AdamW
    lr: float = 2e-3
    #: image encoder
    backbone: Backbone = "resnet10"
    #: ResNet base width
    width: int = field(default=16, metadata=as_flag("N", ge=1, error=POSITIVE))
    #: how much more often human-reviewed episodes are drawn
    reviewed_weight: float = field(default=3.0, metadata=as_flag("W", gt=0, error=SAMPLING))
    #: fraction of the episodes held out and scored at the end
    val_fraction: float = field(default=0.25, metadata=as_flag("F", ge=0, lt=1, error=SAMPLING))
    #: seed of init and sampling
    seed: int = field(default=0, metadata=as_flag("N"))
    #: Random shift of both frames together, px (augmentation).
    shift_px: int = 3
