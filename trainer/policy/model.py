"""The policy network: per-camera ResNet encoders and a diffusion transformer decoder.

Image tokens: each camera has its own ResNet (BasicBlock, GroupNorm, trained jointly; or,
with `image_encoder` patch, a linear patch embedding), shared across timesteps: the current
frame, naive-history frames and keyframes of a camera all go through that camera's encoder.
The final feature map (C, h, w) is flattened into h*w tokens (or, with `image_pool`
keypoints, pooled into one spatial-softmax token: `KeypointPool`), each projected to
`d_model`, plus learned embeddings for the spatial position, the camera, and the slot
(current / history index / keyframe index).

Memory tokens: [diffusion timestep, proprio, task vector?, oracle?, image tokens...].
Queries: one token per predicted action (the noisy action projected, plus a learned position
embedding). A `torch.nn.TransformerDecoder` (pre-norm) lets the action queries self-attend
and cross-attend to the memory; padded history/keyframe tokens are hidden with a key
padding mask. Output: the denoiser's prediction (x0 or epsilon, `cfg.prediction`) per query.

Global conditioning (`cfg.global_cond`): an MLP of [proprio, task vector, oracle, occupied
keyframe slots (`keyframe_count_cond`), occupied history slots (`history_pad="mask"` only)]
plus the timestep embedding is added to every query, as DiT/diffusion-policy FiLM
conditioning does. Tokens alone gave the decoder one task token among dozens it could
average away; measured, the policy then ignored the password (benchmarks/policy_probes.py).
The occupied keyframe slots are what the padding mask already tells attention, as a plain
vector: how many keyframes the policy has been given. The occupied history slots are the
elapsed time (a 14 s window over 12 s episodes fills one slot a second), a clock that the
scripted tempo turns into the task state; so by default window slots before the episode
start replicate the first frame and are neither masked nor counted (`history_pad`).

PTP (paper sec. 5, after Torne et al.): the policy head predicts the past actions at the
history window's times as extra action queries beside the future chunk, denoised jointly;
the past ones carry their own position embeddings and a loss weight (`ptp_weight`).

Only distinct, real frames are encoded: the batch carries each camera's distinct frames
once (`frames[c]`: (U_c, S, S, 3) uint8) and index tensors into them; encoded tokens are
gathered back per slot (encode once, scatter to every use).
"""

from __future__ import annotations

import math
from contextlib import nullcontext

import torch
from torch import Tensor, nn

from trainer.core.batch import PolicyInput
from trainer.core.config import TrainConfig
from trainer.data.dataset import Stats

DEPTHS = {"resnet10": (1, 1, 1, 1), "resnet18": (2, 2, 2, 2), "resnet34": (3, 4, 6, 3)}


def _norm(ch: int) -> nn.GroupNorm:
    return nn.GroupNorm(min(32, max(1, ch // 4)), ch)


class BasicBlock(nn.Module):
    def __init__(self, cin: int, cout: int, stride: int) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(cin, cout, 3, stride, 1, bias=False)
        self.n1 = _norm(cout)
        self.conv2 = nn.Conv2d(cout, cout, 3, 1, 1, bias=False)
        self.n2 = _norm(cout)
        self.down: nn.Module = nn.Identity()
        if stride != 1 or cin != cout:
            self.down = nn.Sequential(nn.Conv2d(cin, cout, 1, stride, bias=False), _norm(cout))

    def forward(self, x: Tensor) -> Tensor:
        y = torch.relu(self.n1(self.conv1(x)))
        y = self.n2(self.conv2(y))
        return torch.relu(y + self.down(x))


class ResNet(nn.Module):
    """ResNet-10/18/34 trunk: (N, 3, S, S) float in [-1, 1] -> (N, 8*width, S/r, S/r) for
    output stride `r` (32, the standard; 16 or 8 leave the last stages undownsampled)."""

    def __init__(self, depth: str, width: int, stride: int = 32) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, width, 7, 2, 3, bias=False), _norm(width), nn.ReLU(), nn.MaxPool2d(3, 2, 1)
        )
        layers: list[nn.Module] = []
        cin = width
        reach = 4  # the stem's stride; each later stage halves the map until `stride`
        for i, n in enumerate(DEPTHS[depth]):
            cout = width * 2**i
            down = i > 0 and reach < stride
            reach *= 2 if down else 1
            for j in range(n):
                layers.append(BasicBlock(cin, cout, 2 if (j == 0 and down) else 1))
                cin = cout
        self.layers = nn.Sequential(*layers)
        self.out_channels = cin

    def forward(self, x: Tensor) -> Tensor:
        return self.layers(self.stem(x))


class PatchEmbed(nn.Module):
    """ViT's patch embedding: (N, 3, S, S) float in [-1, 1] -> (N, channels, ceil(S/p),
    ceil(S/p)), each cell a linear map of one p x p px patch (the frame zero-padded on the
    right and bottom to a multiple of p). No pooling and no nonlinearity: what a linear read
    of the raw pixels finds (a shuffled keypad's layout) is still in the tokens."""

    def __init__(self, patch: int, channels: int) -> None:
        super().__init__()
        self.patch = patch
        self.proj = nn.Conv2d(3, channels, patch, patch)
        self.out_channels = channels

    def forward(self, x: Tensor) -> Tensor:
        over = -x.shape[-1] % self.patch, -x.shape[-2] % self.patch
        return self.proj(nn.functional.pad(x, (0, over[0], 0, over[1])))


def image_encoder(cfg: TrainConfig) -> nn.Module:
    """One camera's image encoder (`cfg.image_encoder`); its map has 8 * `encoder_width`
    channels and side `feature_side(image_size, feature_stride)` either way."""
    if cfg.image_encoder == "patch":
        return PatchEmbed(cfg.feature_stride, 8 * cfg.encoder_width)
    return ResNet(cfg.backbone, cfg.encoder_width, cfg.feature_stride)


def feature_side(image_size: int, stride: int = 32) -> int:
    """Side of the final ResNet feature map for a square input (output `stride`, ceil)."""
    s = image_size
    for _ in range(stride.bit_length() - 1):
        s = (s + 1) // 2
    return s


class KeypointPool(nn.Module):
    """Spatial softmax (Levine et al. 2016; Diffusion Policy's image pooling): a 1x1 conv
    makes `k` maps of a (C, side, side) feature map, each softmaxed over its cells with a
    learned temperature; the expected x and y in [-1, 1] of each map, beside the feature
    map's mean over cells (what is seen, not only where): (N, C, side, side) ->
    (N, 2k + C)."""

    grid: Tensor  # (hw, 2) cell centres, x then y

    def __init__(self, channels: int, k: int, side: int) -> None:
        super().__init__()
        self.conv = nn.Conv2d(channels, k, 1)
        self.log_temp = nn.Parameter(torch.zeros(()))
        axis = torch.linspace(-1.0, 1.0, side) if side > 1 else torch.zeros(1)
        ys, xs = torch.meshgrid(axis, axis, indexing="ij")
        self.register_buffer("grid", torch.stack([xs.flatten(), ys.flatten()], 1))
        self.out_dim = 2 * k + channels

    def forward(self, fm: Tensor) -> Tensor:
        logits = self.conv(fm).flatten(2) / self.log_temp.exp()  # (N, k, hw)
        where = torch.softmax(logits, dim=-1) @ self.grid  # (N, k, 2)
        return torch.cat([where.flatten(1), fm.mean((2, 3))], 1)


def timestep_embedding(t: Tensor, dim: int) -> Tensor:
    """Sinusoidal embedding of integer diffusion steps: (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000) * torch.arange(half, device=t.device) / half)
    ang = t.float()[:, None] * freqs[None]
    return torch.cat([ang.sin(), ang.cos()], dim=1)


class Policy(nn.Module):
    """Noise-prediction network eps_theta(noisy actions, k, observation)."""

    def __init__(self, cfg: TrainConfig, stats: Stats, n_cams: int) -> None:
        super().__init__()
        d = cfg.d_model
        self.cfg, self.n_cams = cfg, n_cams
        self.encoders = nn.ModuleList(image_encoder(cfg) for _ in range(n_cams))
        feat = 8 * cfg.encoder_width  # channels of the encoder's map (`image_encoder`)
        side = feature_side(cfg.image_size, cfg.feature_stride)
        self.keypoints = (
            KeypointPool(feat, cfg.keypoints, side) if cfg.image_pool == "keypoints" else None
        )
        self.n_spatial = 1 if self.keypoints is not None else side**2
        self.img_proj = nn.Linear(self.keypoints.out_dim if self.keypoints else feat, d)
        self.spatial_emb = nn.Parameter(torch.randn(self.n_spatial, d) * 0.02)
        self.camera_emb = nn.Parameter(torch.randn(n_cams, d) * 0.02)
        self.current_emb = nn.Parameter(torch.randn(d) * 0.02)
        self.T, self.K = stats.history_len, stats.max_keyframes
        self.hist_emb = nn.Parameter(torch.randn(max(self.T, 1), d) * 0.02) if self.T else None
        self.kf_emb = nn.Parameter(torch.randn(max(self.K, 1), d) * 0.02) if self.K else None
        self.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        #: Which slot masks enter the global conditioning (see the module docstring).
        self.count_kf = bool(self.K) and cfg.keyframe_count_cond
        self.count_hist = bool(self.T) and cfg.history_pad == "mask"
        n_cond = stats.proprio_dim + stats.task_dim + stats.oracle_dim
        n_cond += self.K * self.count_kf + self.T * self.count_hist
        self.cond_mlp = (
            nn.Sequential(nn.Linear(n_cond, d), nn.SiLU(), nn.Linear(d, d))
            if cfg.global_cond
            else None
        )
        self.proprio_proj = nn.Linear(stats.proprio_dim, d)
        self.task_proj = nn.Linear(stats.task_dim, d) if stats.task_dim else None
        self.oracle_proj = nn.Linear(stats.oracle_dim, d) if stats.oracle_dim else None
        self.type_emb = nn.Parameter(torch.randn(4, d) * 0.02)  # time, proprio, task, oracle
        A = stats.action_dim
        self.action_in = nn.Linear(A, d)
        self.action_pos = nn.Parameter(torch.randn(cfg.chunk, d) * 0.02)
        layer = nn.TransformerDecoderLayer(
            d, cfg.n_heads, 4 * d, cfg.dropout, activation="gelu", batch_first=True, norm_first=True
        )
        self.decoder = nn.TransformerDecoder(layer, cfg.n_layers, norm=nn.LayerNorm(d))
        self.action_out = nn.Linear(d, A)
        # PTP: one extra query per history slot, predicting the action at that slot's time.
        ptp = cfg.needs.past_actions and self.T
        self.past_pos = nn.Parameter(torch.randn(self.T, d) * 0.02) if ptp else None

    @property
    def n_past(self) -> int:
        """Past-action queries before the chunk (PTP's history slots; 0 otherwise)."""
        return self.T if self.past_pos is not None else 0

    # -- observation
    def encode_frames(self, frames: list[Tensor]) -> list[Tensor]:
        """Per camera: (U, S, S, 3) uint8 -> (U, n_spatial, d) tokens (camera emb added)."""
        out = []
        for c, (enc, f) in enumerate(zip(self.encoders, frames, strict=True)):
            x = f.permute(0, 3, 1, 2).float().div(127.5).sub(1.0)
            with torch.no_grad() if self.cfg.freeze_encoder else nullcontext():
                fm = enc(x)  # (U, C, h, w); a frozen encoder needs no backward pass
            flat = self.keypoints(fm)[:, None] if self.keypoints else fm.flatten(2).transpose(1, 2)
            tok = self.img_proj(flat)  # (U, n_spatial, d)
            out.append(tok + self.spatial_emb + self.camera_emb[c])
        return out

    def observation(self, batch: PolicyInput) -> tuple[Tensor, Tensor, Tensor | None]:
        """Memory tokens without the timestep: (B, M, d), key padding mask (B, M) (True =
        ignore), and the global conditioning vector (B, d) (None without `global_cond`)."""
        toks = self.encode_frames(batch["frames"])
        B = batch["proprio"].shape[0]
        d = self.cfg.d_model
        parts = [self.proprio_proj(batch["proprio"])[:, None] + self.type_emb[1]]
        masks = [torch.zeros(B, 1, dtype=torch.bool, device=batch["proprio"].device)]
        if self.task_proj is not None:
            parts.append(self.task_proj(batch["task"])[:, None] + self.type_emb[2])
            masks.append(masks[0])
        if self.oracle_proj is not None:
            parts.append(self.oracle_proj(batch["oracle"])[:, None] + self.type_emb[3])
            masks.append(masks[0])
        hw = self.n_spatial
        for c in range(self.n_cams):
            parts.append(toks[c][batch["cur"][:, c]] + self.current_emb)
            masks.append(masks[0].expand(B, hw))
        if self.hist_emb is not None:
            valid = batch["hist_valid"]  # (B, T)
            for c in range(self.n_cams):
                h = toks[c][batch["hist"][..., c]] + self.hist_emb[:, None]  # (B, T, hw, d)
                parts.append(h.reshape(B, -1, d))
                masks.append((~valid)[..., None].expand(B, self.T, hw).reshape(B, -1))
        if self.kf_emb is not None:
            valid = batch["kf_valid"]
            for c in range(self.n_cams):
                k = toks[c][batch["kf"][..., c]] + self.kf_emb[:, None]  # (B, K, hw, d)
                parts.append(k.reshape(B, -1, d))
                masks.append((~valid)[..., None].expand(B, self.K, hw).reshape(B, -1))
        cond = None
        if self.cond_mlp is not None:
            flat = [batch["proprio"]]
            if self.task_proj is not None:
                flat.append(batch["task"])
            if self.oracle_proj is not None:
                flat.append(batch["oracle"])
            if self.count_kf:
                flat.append(batch["kf_valid"].to(batch["proprio"].dtype))
            if self.count_hist:
                flat.append(batch["hist_valid"].to(batch["proprio"].dtype))
            cond = self.cond_mlp(torch.cat(flat, 1))
        return torch.cat(parts, 1), torch.cat(masks, 1), cond

    # -- denoiser
    def denoise(
        self, noisy: Tensor, k: Tensor, memory: Tensor, pad: Tensor, cond: Tensor | None = None
    ) -> Tensor:
        """Denoiser output for noisy actions (B, n_past + chunk, A) at steps k (B,), given
        memory (B, M, d), its padding mask and the global conditioning (B, d) -> same shape
        as `noisy` (x0 or eps per `cfg.prediction`)."""
        t = self.time_mlp(timestep_embedding(k, self.cfg.d_model))
        mem = torch.cat([t[:, None] + self.type_emb[0], memory], 1)
        pad = torch.cat([torch.zeros_like(pad[:, :1]), pad], 1)
        pos: Tensor = self.action_pos
        if self.past_pos is not None:
            pos = torch.cat([self.past_pos, pos], 0)
        q = self.action_in(noisy) + pos
        if cond is not None:
            q = q + (t + cond)[:, None]
        h = self.decoder(q, mem, memory_key_padding_mask=pad)
        return self.action_out(h)

    def forward(self, batch: PolicyInput, noisy: Tensor, k: Tensor) -> Tensor:
        """Denoiser output (B, n_past + chunk, A) for a training batch."""
        memory, pad, cond = self.observation(batch)
        return self.denoise(noisy, k, memory, pad, cond)
