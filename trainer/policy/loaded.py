"""Inference API: `load_policy(run_dir)` -> a policy that acts from observations.

```
from trainer.policy.observation import Observation

policy = load_policy("runs/ds_bpp")
policy.reset()
chunk = policy.act(Observation(images={"/cam_wrist/image/compressed": rgb},  # (H, W, 3) uint8
                               proprio=q,                           # (D,) joint positions
                               task_vector=v,                       # (V,) or None
                               keyframe_images=[{"/cam_wrist/image/compressed": kf_rgb}],
                               t_s=1.2))                            # seconds since reset
# chunk: (chunk, action_dim) float32 absolute joint targets at the control rate
```

Keyframes at inference are all keyframes detected so far (no latency mask; the paper's
K_t), oldest first; beyond the training maximum only the first ones are used. `naive` and
`ptp` policies keep their own history buffer: give `t_s` (seconds since `reset`) in each
`Observation`, and call `observe(obs_images, t_s)` for frames seen between `act` calls so
the strided window can be filled (slots before the first observed frame show that frame, or
are masked for runs trained with `history_pad="mask"`, as at an episode start in training).
`oracle` policies need `Observation.oracle` (the one-hot task state). Weights are the EMA
weights; actions are sampled with DDIM (`inference_steps`, default 10).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path

import numpy as np
import torch

from data_schemas.episode import newest_at_or_before
from data_schemas.errors import BppError
from trainer.core.batch import PolicyInput
from trainer.core.checkpoint import INDEX, load_checkpoint
from trainer.core.config import METHODS, MethodNeeds, TrainConfig
from trainer.core.history import NS, naive_window
from trainer.data.dataset import InputSizes, Stats
from trainer.data.frame_cache import resize_rgb
from trainer.policy.diffusion import Diffusion
from trainer.policy.model import Policy
from trainer.policy.observation import Observation, Vector


class PolicyInputError(BppError):
    """act() got an observation that does not match the trained policy."""


@dataclass(frozen=True)
class PolicyConfig(InputSizes):
    """What a caller needs to feed and interpret a policy: the run's `InputSizes` and rates,
    and these."""

    task: str
    method: str
    cameras: tuple[str, ...]
    image_size: int
    chunk: int
    action_dim: int
    proprio_dim: int
    #: The topics the actions and proprio were read from in training (`/action`, a
    #: `--action-topic`), so a runtime or evaluator feeds and reads the same streams; ""
    #: for runs from before bpp-train recorded them (picked per episode then).
    action_topic: str = ""
    proprio_topic: str = ""

    @property
    def needs(self) -> MethodNeeds:
        """What the policy's method reads (`METHODS`); a stand-in that is no trained method
        (the probes' scripted expert) reads nothing beyond the current observation."""
        return METHODS.get(self.method, METHODS["current"])


class LoadedPolicy:
    """A trained policy in eval mode with EMA weights."""

    def __init__(
        self,
        model: Policy,
        cfg: TrainConfig,
        stats: Stats,
        config: PolicyConfig,
        device: torch.device,
    ) -> None:
        self.model, self.train_cfg, self.stats, self.config = model, cfg, stats, config
        self.device = device
        self.diffusion = Diffusion(cfg.diffusion_steps, cfg.prediction)
        self._a_mean = np.asarray(stats.action_mean, np.float32)
        self._a_std = np.asarray(stats.action_std, np.float32)
        self._p_mean = np.asarray(stats.proprio_mean, np.float32)
        self._p_std = np.asarray(stats.proprio_std, np.float32)
        self.reset()

    def reset(self, seed: int = 0) -> None:
        """Forget the history buffer and reseed the sampler (call at each episode start)."""
        self._gen = torch.Generator().manual_seed(seed)
        self._buffer: list[tuple[int, dict[str, np.ndarray]]] = []
        self._last_t: int | None = None
        #: The network input of the latest `act` (a batch of one), for probes.
        self.last_input: PolicyInput | None = None

    def reseed(self, seed: int) -> None:
        """Reseed the sampler only (the history buffer stays): equal seeds, equal noise."""
        self._gen = torch.Generator().manual_seed(seed)

    def _prep(self, images: Mapping[str, np.ndarray], what: str) -> dict[str, np.ndarray]:
        out = {}
        for cam in self.config.cameras:
            if cam not in images:
                raise PolicyInputError(
                    f"{what}: missing camera {cam}; the policy was trained "
                    f"on {', '.join(self.config.cameras)}"
                )
            img = np.asarray(images[cam])
            if img.ndim != 3 or img.shape[2] != 3 or img.dtype != np.uint8:
                raise PolicyInputError(
                    f"{what}: {cam} must be (H, W, 3) uint8, got {img.shape} {img.dtype}"
                )
            out[cam] = resize_rgb(img, self.config.image_size)
        return out

    def observe(self, obs_images: Mapping[str, np.ndarray], t_s: float) -> None:
        """Add a frame to the history buffer (naive/ptp); other methods ignore it."""
        if self.config.history_len:
            self._push(round(t_s * NS), self._prep(obs_images, "observe"))

    def _push(self, t_ns: int, frames: dict[str, np.ndarray]) -> None:
        if self._buffer and t_ns < self._buffer[-1][0]:
            raise PolicyInputError("observe/act: t_s must not go backwards; call reset()")
        if self._buffer and t_ns == self._buffer[-1][0]:
            self._buffer[-1] = (t_ns, frames)
        else:
            self._buffer.append((t_ns, frames))

    @torch.no_grad()
    def act(self, obs: Observation) -> np.ndarray:
        """The next action chunk, (chunk, action_dim) float32, in the action stream's units."""
        c = self.config
        cur = self._prep(obs.images, "act")
        if obs.t_s is None:
            step = round(NS / c.obs_rate_hz) if c.obs_rate_hz > 0 else NS // 15
            t_ns = 0 if self._last_t is None else self._last_t + step
        else:
            t_ns = round(obs.t_s * NS)
        self._last_t = t_ns
        if c.history_len:
            self._push(t_ns, cur)
        p = _vector("proprio", obs.proprio, c.proprio_dim)
        tv = _vector("task_vector", [] if obs.task_vector is None else obs.task_vector, c.task_dim)
        ov = np.zeros(0, np.float32)
        if c.oracle_dim:
            if obs.oracle is None:
                raise PolicyInputError("act: this is an oracle policy; set Observation.oracle")
            ov = _vector("oracle", obs.oracle, c.oracle_dim)
        kfs = [
            self._prep(k, f"keyframe {i}")
            for i, k in enumerate(list(obs.keyframe_images)[: c.max_keyframes])
        ]
        batch = self._policy_input(cur, *self._history(t_ns, cur), kfs, p, tv, ov)
        self.last_input = batch
        memory, pad, cond = self.model.observation(batch)

        def model_fn(x: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
            return self.model.denoise(x, k, memory, pad, cond)

        n_past = self.model.n_past  # PTP samples its past actions too; only the chunk acts
        x = self.diffusion.sample(
            model_fn,
            (1, n_past + c.chunk, c.action_dim),
            self.train_cfg.inference_steps,
            self._gen,
            self.device,
        )
        a = x[0, n_past:].float().cpu().numpy() * self._a_std + self._a_mean
        return a.astype(np.float32)

    def _history(
        self, t_ns: int, cur: dict[str, np.ndarray]
    ) -> tuple[list[dict[str, np.ndarray]], np.ndarray]:
        """The naive window's frames from the buffer at `t_ns` (`cur` in slots that are
        masked) and (T,) bool validity; empty for methods without a window."""
        c = self.config
        hist_frames: list[dict[str, np.ndarray]] = []
        hist_valid = np.zeros(c.history_len, bool)
        if c.history_len:
            times, valid = naive_window(
                t_ns, c.history_horizon_s, c.history_stride_s, self._buffer[0][0]
            )
            bt = np.asarray([b[0] for b in self._buffer], np.int64)
            idx = newest_at_or_before(bt, times)
            if self.train_cfg.history_pad == "replicate":
                # Clamped times find the first buffered frame: every slot is a real frame.
                idx = np.maximum(idx, 0)
                valid = np.ones_like(valid)
            for j in range(c.history_len):
                ok = bool(valid[j]) and idx[j] >= 0
                hist_valid[j] = ok
                hist_frames.append(self._buffer[int(idx[j])][1] if ok else cur)
        return hist_frames, hist_valid

    def _policy_input(
        self,
        cur: dict[str, np.ndarray],
        hist_frames: list[dict[str, np.ndarray]],
        hist_valid: np.ndarray,
        kfs: list[dict[str, np.ndarray]],
        p: np.ndarray,
        tv: np.ndarray,
        ov: np.ndarray,
    ) -> PolicyInput:
        """A batch of one on the device. Frames per camera: [current, history slots...,
        keyframes...]; masks for padding."""
        c = self.config
        kf_valid = np.zeros(c.max_keyframes, bool)
        kf_valid[: len(kfs)] = True
        frames = []
        for cam in c.cameras:
            stack = [cur[cam]] + [h[cam] for h in hist_frames] + [k[cam] for k in kfs]
            frames.append(torch.from_numpy(np.stack(stack)).to(self.device))
        hist_ix = np.arange(1, 1 + c.history_len) * hist_valid
        kf_ix = np.zeros(c.max_keyframes, np.int64)
        kf_ix[: len(kfs)] = np.arange(1 + c.history_len, 1 + c.history_len + len(kfs))
        n_cams = len(c.cameras)

        def dev(a: np.ndarray) -> torch.Tensor:
            return torch.from_numpy(a).to(self.device)

        return PolicyInput(
            frames=frames,
            cur=dev(np.zeros((1, n_cams), np.int64)),
            hist=dev(np.repeat(hist_ix[None, :, None], n_cams, 2)),
            hist_valid=dev(hist_valid[None]),
            kf=dev(np.repeat(kf_ix[None, :, None], n_cams, 2)),
            kf_valid=dev(kf_valid[None]),
            proprio=dev(((p - self._p_mean) / self._p_std)[None]),
            task=dev(tv[None]),
            oracle=dev(ov[None]),
        )


def _vector(name: str, value: Vector | None, dim: int) -> np.ndarray:
    """`value` as a (dim,) float32 vector. Raises PolicyInputError naming `name`."""
    v = np.asarray(value, np.float32).reshape(-1)
    if v.shape[0] != dim:
        raise PolicyInputError(f"act: {name} has {v.shape[0]} values, expected {dim}")
    return v


def load_policy(run_dir: str | Path, device: str = "cpu") -> LoadedPolicy:
    """The EMA policy of the latest checkpoint in `run_dir` (verified; never unpickles)."""
    run_dir = Path(run_dir)
    ck = load_checkpoint(run_dir, kinds=("ema",))
    cfg = TrainConfig.from_json(ck.meta.get("config"), f"{run_dir / INDEX}: config")
    stats = Stats.from_json(ck.meta.get("stats"), f"{run_dir / INDEX}: stats")
    cameras = tuple(ck.meta["cameras"])
    dev = torch.device(device)
    model = Policy(cfg, stats, len(cameras))
    model.load_state_dict(ck.ema)
    model.to(dev).eval()
    pc = PolicyConfig(
        task=cfg.task,
        method=cfg.method,
        cameras=cameras,
        image_size=cfg.image_size,
        chunk=cfg.chunk,
        action_dim=stats.action_dim,
        proprio_dim=stats.proprio_dim,
        action_topic=cfg.action_topic or "",
        proprio_topic=cfg.proprio_topic or "",
        **{f.name: getattr(stats, f.name) for f in fields(InputSizes)},
    )
    return LoadedPolicy(model, cfg, stats, pc, dev)
