"""Training configuration: one frozen dataclass, named presets in Python (no YAML).

`PRESETS["paper"]` follows the paper's appendix (ResNet34 per camera, 7-layer 512-wide
transformer decoder, 8 heads, dropout 0.1, chunk 50, 224 px). `PRESETS["small"]`, the
default, keeps the same structure at the smallest size measured to learn the sim memory
tasks on two CPU cores (32 px, ResNet10 at width 8, 2 layers x 64 wide, 8,000 steps at lr
1e-3; benchmarks/sim_table.py --budget defaults). `PRESETS["medium"]` doubles the widths at
96 px for tasks that need finer detail. `cpu` is small's earlier name. For keyframe methods
(bpp) the CPU presets draw samples in runs of 8 per episode (`episode_group`) so the
keyframes of a batch repeat and are encoded once (benchmarks/train_step.py); the other
methods shuffle plainly. The paper preset keeps plain shuffling.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

from data_schemas.cli_flags import as_flag
from data_schemas.records import decode, encode
from trainer.core.history import VLM_LATENCY_S

Method = Literal["current", "naive", "ptp", "bpp", "oracle"]


@dataclass(frozen=True)
class MethodNeeds:
    """What a training method conditions on and learns (paper section 4)."""

    #: A uniformly strided window of past frames (`naive`, `ptp`).
    window: bool = False
    #: Latency-masked keyframes from the sidecars in training, a live detector at inference.
    keyframes: bool = False
    #: The privileged task-state vector from sim ground truth.
    oracle: bool = False
    #: PTP's auxiliary loss: the past actions at the window times are denoised too.
    past_actions: bool = False


#: Every method and what it needs, in the order of `Method` (the `--method` choices).
METHODS: dict[str, MethodNeeds] = {
    "current": MethodNeeds(),
    "naive": MethodNeeds(window=True),
    "ptp": MethodNeeds(window=True, past_actions=True),
    "bpp": MethodNeeds(keyframes=True),
    "oracle": MethodNeeds(oracle=True),
}
Backbone = Literal["resnet10", "resnet18", "resnet34"]
BACKBONES: tuple[Backbone, ...] = get_args(Backbone)
Precision = Literal["auto", "bf16", "fp32"]
FeatureStride = Literal[4, 8, 16, 32]
ImagePool = Literal["flatten", "keypoints"]
ImageEncoder = Literal["resnet", "patch"]
HistoryWindow = Literal["data", "paper"]
#: How naive/PTP window slots before the episode start are filled (`TrainConfig.history_pad`).
HistoryPad = Literal["replicate", "mask"]
#: What the denoiser outputs (trainer/policy/diffusion.py says why `sample` is the default).
Prediction = Literal["sample", "epsilon"]
PREDICTIONS: tuple[Prediction, ...] = get_args(Prediction)


@dataclass(frozen=True)
class TrainConfig:
    """Everything that decides what a run computes. Saved as JSON in the run folder.

    The field defaults are only a base (tests build small configs from them); runs start
    from a preset (`make_config`), and bpp-train's default preset is `small`."""

    #: Task name (data_schemas.tasks); selects history horizon/stride and the sidecars.
    task: str = "drawer_search"
    #: History method: current | naive | ptp | bpp | oracle (paper section 4).
    method: Method = "bpp"
    #: Name of the preset this config started from (informational).
    preset: str = "small"
    #: Image topics to use (repeatable; `--camera` too), exactly, or as the format names
    #: them (LeRobot `observation.images.top`, ALOHA `/observations/images/cam_high`);
    #: empty means every colour camera of the first episode.
    cameras: tuple[str, ...] = ()
    #: The action stream: a topic, exactly, or as the format names it (LeRobot column
    #: `action`, ALOHA `/action`). None: `/action`, else the one topic whose name contains
    #: "action" (two such and no flag is refused). A saved run holds the topic it used.
    action_topic: str | None = None
    #: The proprio stream (joint positions), named like `action_topic`. None:
    #: `/joint_states` (LeRobot `observation.state`, ALOHA `/observations/qpos`), else the
    #: one other JointState topic.
    proprio_topic: str | None = None
    #: Square training resolution, px; frames are resized (aspect ratio not kept).
    image_size: int = field(default=64, metadata=as_flag(ge=1))
    #: Image encoder family. resnet: the `backbone` trunk. patch: a ViT-style linear patch
    #: embedding, one token per `feature_stride` px square patch (a linear map of the raw
    #: pixels, so nothing a linear read of the frame finds is pooled away; the transformer
    #: does all the seeing).
    image_encoder: ImageEncoder = "resnet"
    #: Image encoder: BasicBlock ResNet depth (`image_encoder` resnet).
    backbone: Backbone = "resnet10"
    #: Channels of the first ResNet stage (64 is the standard ResNet; smaller is narrower).
    encoder_width: int = 16
    #: Output stride of the image encoder, px per token side: 32 (the standard ResNet)
    #: pools a 32 px frame into one image token; 16, 8 and 4 keep the last one, two or three
    #: stages at full resolution, so a 32 px frame gives 2x2, 4x4 or 8x8 tokens (or one
    #: keypoint map of that size, `image_pool`), for small details whose place in the frame
    #: matters (a shuffled keypad's caps, a lemon).
    feature_stride: FeatureStride = 32
    #: How a camera's final feature map (C, h, w) becomes tokens. flatten: one token per
    #: cell. keypoints: one token per frame from a spatial softmax, the expected image x and
    #: y of each of `keypoints` learned feature maps, beside the map's mean over cells:
    #: where a small thing is (a lemon, a coloured cap) as a number, not a cell to attend to.
    image_pool: ImagePool = "flatten"
    #: Learned keypoint maps of `image_pool` keypoints.
    keypoints: int = field(default=32, metadata=as_flag(ge=1))
    #: Transformer width (token size).
    d_model: int = 128
    #: Transformer decoder layers.
    n_layers: int = 2
    #: Attention heads.
    n_heads: int = 4
    #: Dropout in the transformer.
    dropout: float = 0.0
    #: Actions predicted per sample (the action chunk), steps of the action stream.
    chunk: int = field(default=50, metadata=as_flag(ge=1))
    #: Training steps (optimizer updates).
    steps: int = field(default=2000, metadata=as_flag(ge=1))
    #: Global batch size (split across DDP processes).
    batch_size: int = field(default=32, metadata=as_flag(ge=1))
    #: Peak learning rate of AdamW.
    lr: float = 3e-4
    #: AdamW weight decay.
    weight_decay: float = 1e-4
    #: Linear warm-up steps before the cosine decay.
    warmup_steps: int = 100
    #: Final learning rate as a fraction of `lr` at the end of the cosine decay.
    min_lr_ratio: float = 0.1
    #: Gradient-norm clip (0 disables).
    grad_clip: float = 1.0
    #: Keyframe detection latency Delta for training, seconds (K_t^Delta, paper eq. 2).
    #: None: 3 s (a remote VLM, the paper's), or 0 s when every sidecar was labeled by a
    #: detector that answers on this machine (stub, distilled, or an OpenAI-compatible
    #: server on loopback).
    latency_s: float | None = None
    #: Naive/PTP window horizon, seconds. None: sized per `history_window`.
    history_horizon_s: float | None = None
    #: How an unset horizon is sized: `data` (covers the 90th-percentile episode, so the
    #: window holds every event a policy must remember) or `paper` (the task's table).
    history_window: HistoryWindow = "data"
    #: Naive/PTP window stride, seconds. None: the task's stride (its table in the paper).
    history_stride_s: float | None = None
    #: Window slots before the episode start: `replicate` shows the first frame there and
    #: treats every slot alike, so the window's inputs are a function of the frames alone;
    #: `mask` hides them from attention and feeds the occupied-slot vector to the global
    #: conditioning, which hands the policy the elapsed time (an ablation).
    history_pad: HistoryPad = "replicate"
    #: Feed the occupied keyframe slots (how many keyframes were detected) to the global
    #: conditioning beside the padding mask; off is the ablation without the count vector.
    keyframe_count_cond: bool = True
    #: Weight of the PTP past-action loss.
    ptp_weight: float = 1.0
    #: DDPM diffusion steps used in training.
    diffusion_steps: int = 100
    #: What the denoiser predicts: `sample` (the clean chunk x0) or `epsilon` (the noise).
    #: Both are DDPM; x0 prediction is what made policies read their conditioning.
    prediction: Prediction = "sample"
    #: Also feed a global conditioning vector (proprio, task vector, oracle and the
    #: occupied keyframe/history slots) to every action query, beside the memory tokens.
    global_cond: bool = True
    #: Run folder whose policy's image encoders (its EMA weights) initialise this run's;
    #: backbone, width, resolution and cameras must match. None: random initialisation.
    encoder_init: str | None = None
    #: Keep the image encoders fixed (not trained; the paper's frozen-encoder ablation,
    #: appendix Table 3, freezes encoders taken from a current-observation policy).
    freeze_encoder: bool = False
    #: DDIM steps used by the inference sampler.
    inference_steps: int = 10
    #: EMA decay of the weights kept for inference.
    ema_decay: float = 0.995
    #: Seed for initialisation, data order, noise and dropout.
    seed: int = 0
    #: "auto" (cuda if available, else cpu), "cpu", "cuda", "cuda:1", ...
    device: str = "auto"
    #: Matmul precision: auto (bf16 autocast on CUDA, fp32 on CPU), bf16 or fp32.
    precision: Precision = "auto"
    #: Fraction of the episodes held out (evenly spread) for the open-loop chunk error
    #: logged to metrics.jsonl at each checkpoint (`val_chunk_mae`); 0 trains on all.
    val_fraction: float = 0.0
    #: Episodes held out (evenly spread) instead of `val_fraction` of them, so a small
    #: dataset keeps a held-out set for the chunk error and `bpp-eval RUN --offline`; one
    #: episode always trains. None: `val_fraction` decides.
    val_episodes: int | None = field(default=None, metadata=as_flag(ge=0))
    #: Log a metrics line every N steps.
    log_every: int = field(default=10, metadata=as_flag(ge=1))
    #: Save a checkpoint every N steps (and at the end).
    ckpt_every: int = field(default=500, metadata=as_flag(ge=1))
    #: Samples drawn in runs of this many from one episode (1: plain shuffle). Runs share
    #: keyframes, so bpp encodes fewer distinct keyframe images per batch; a preset's value
    #: applies to bpp only (other methods shuffle plainly unless this is given).
    episode_group: int = 1
    #: Worker processes for data: a cold frame cache is decoded this many episodes at once,
    #: and the DataLoader uses this many (0: both in the training process).
    num_workers: int = 0
    #: Frame cache folder. None: `.bpp_frame_cache` beside the run folder (RUN_DIR/..).
    cache_dir: str | None = None
    #: Folder the sidecars were written to with `bpp-label --out` (mirroring paths relative
    #: to each PATH). None: the sidecars beside the episodes.
    sidecar_dir: str | None = None

    @property
    def needs(self) -> MethodNeeds:
        """What this run's method needs (`METHODS`)."""
        return METHODS[self.method]

    @property
    def delta_s(self) -> float:
        """The training latency Delta, s (a saved run always has it resolved; 3 s, the
        paper's VLM latency, for a config that never met its sidecars)."""
        return self.latency_s if self.latency_s is not None else VLM_LATENCY_S

    def replace(self, **kw: Any) -> TrainConfig:
        return dataclasses.replace(self, **kw)

    def to_json(self) -> dict[str, Any]:
        return encode(self)

    @staticmethod
    def from_json(d: object, where: str) -> TrainConfig:
        """A saved config (`where`: the file and key it came from, for errors). Runs saved
        before a field existed computed what its `LEGACY` value computes. Raises
        RecordError naming `where` and the field."""
        return decode(TrainConfig, d, where, DAMAGED_RUN, legacy=LEGACY)


#: The fix a damaged run record's error names.
DAMAGED_RUN = "the run folder is damaged; restore it or train again"
#: Values of fields added later, for configs saved before them (so old runs still load).
LEGACY: dict[str, Any] = {
    "prediction": "epsilon",
    "global_cond": False,
    "history_window": "paper",
    "history_pad": "mask",
    "keyframe_count_cond": True,
    "feature_stride": 32,
    "image_encoder": "resnet",
    "image_pool": "flatten",
    "keypoints": 32,
    # Runs from before the topics were recorded picked them per episode (trainer.data.episodes).
    "action_topic": "",
    "proprio_topic": "",
}

PRESETS: dict[str, TrainConfig] = {
    "paper": TrainConfig(
        preset="paper",
        image_size=224,
        backbone="resnet34",
        encoder_width=64,
        d_model=512,
        n_layers=7,
        n_heads=8,
        dropout=0.1,
        chunk=50,
        steps=100_000,
        batch_size=64,
        lr=1e-4,
        warmup_steps=1000,
        ema_decay=0.999,
        log_every=50,
        ckpt_every=5000,
        num_workers=4,
    ),
    # The default, measured to learn the sim memory tasks end to end on a 2-core CPU
    # (benchmarks/sim_table.py --budget cpu and --budget defaults, docs/sim_table.md): 32
    # px frames give one image token per camera, and lr 1e-3 reached in 4k steps what 3e-4
    # reached in 8k. About 12 minutes a run on two cores (naive 20).
    "small": TrainConfig(
        preset="small",
        image_size=32,
        backbone="resnet10",
        encoder_width=8,
        d_model=64,
        n_layers=2,
        n_heads=4,
        dropout=0.0,
        chunk=50,
        steps=8000,
        batch_size=32,
        lr=1e-3,
        warmup_steps=100,
        ema_decay=0.995,
        log_every=10,
        ckpt_every=1000,
        num_workers=0,
        episode_group=8,
        val_fraction=0.05,
    ),
}


#: Small's structure and schedule at 96 px with twice the widths, for tasks whose details a
#: 32 px frame loses (digit caps, lemons). Measured: docs/sim_table.md.
PRESETS["medium"] = PRESETS["small"].replace(
    preset="medium", image_size=96, encoder_width=16, d_model=128
)
#: `cpu` was small's name before it became the default; earlier commands keep working.
PRESETS["cpu"] = PRESETS["small"].replace(preset="cpu")


def make_config(preset: str = "small", **overrides: Any) -> TrainConfig:
    """The preset called `preset` with `overrides` applied (None values are ignored).

    A preset's `episode_group` applies to keyframe methods (bpp) only, where shared
    keyframes make it pay; other methods encode nothing shared and would only get more
    correlated batches."""
    base = PRESETS[preset]
    given = {k: v for k, v in overrides.items() if v is not None}
    cfg = base.replace(**given)
    if "episode_group" not in given and not cfg.needs.keyframes:
        cfg = cfg.replace(episode_group=1)
    return cfg
