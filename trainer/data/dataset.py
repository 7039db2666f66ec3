"""Training samples at each episode's observation rate, with history by method.

A sample is a time t = a frame time of the first camera (the observation rate). It holds
the current frame of every camera, proprio (newest joint state at or before t), the task
vector, and the next `chunk` actions (the first action at or after t onwards, padded with
the last action and masked at the end). History by method:

- `current`: none;
- `naive`: frames at t - k * stride, k = T..1; slots before the episode start show the
  first frame (`history_pad="replicate"`, the default, all slots valid) or are masked
  (`"mask"`, the ablation whose validity vector is the elapsed time);
- `ptp`: the naive window plus the actions at the window times (auxiliary targets);
- `bpp`: frames at the latency-masked keyframes K_t^Delta, padded to the dataset's
  maximum keyframe count with a mask;
- `oracle`: the ground-truth oracle vector newest at or before t.

Frames are referred to by global ids per camera; `collate` loads each distinct frame of a
batch once, so the model encodes frames that repeat in a batch (and never padding) once.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from data_schemas.episode import newest_at_or_before
from data_schemas.records import decode, encode
from data_schemas.tasks import Task
from trainer.core.batch import Batch
from trainer.core.config import DAMAGED_RUN, TrainConfig
from trainer.core.history import (
    NS,
    data_horizon,
    latency_mask,
    naive_window,
    task_window,
    window_size,
)
from trainer.data.episodes import EpisodeArrays


@dataclass(frozen=True)
class InputSizes:
    """A run's inputs beyond the frames and proprio, and its rates: saved in `Stats`, and
    given to whoever feeds the policy in `trainer.policy.loaded.PolicyConfig`."""

    #: Task vector length, `(task_dim,)`.
    task_dim: int
    #: Privileged task-state length, `(oracle_dim,)`; 0 but for oracle runs.
    oracle_dim: int
    #: Keyframes the policy conditions on at most; 0 but for keyframe methods.
    max_keyframes: int
    #: Frames of the naive/ptp window, one per `history_stride_s` s over the last
    #: `history_horizon_s` s; 0 for methods without a window.
    history_len: int
    history_horizon_s: float
    history_stride_s: float
    #: Rate of the action stream the chunk is expressed at, Hz.
    control_rate_hz: float
    #: Camera rate of the training data, Hz.
    obs_rate_hz: float


@dataclass(frozen=True)
class Normalization:
    """Per-dimension means and stds of the actions `(action_dim,)` and proprio
    `(proprio_dim,)`, in the units of the training data."""

    action_mean: tuple[float, ...]
    action_std: tuple[float, ...]
    proprio_mean: tuple[float, ...]
    proprio_std: tuple[float, ...]


@dataclass(frozen=True)
class Stats(InputSizes, Normalization):
    """Normalization statistics and sizes saved with a run.

    Its fields are `Normalization`'s, then `InputSizes`' (a dataclass takes the fields of
    its last base first): the order of the saved JSON and of positional arguments."""

    @property
    def action_dim(self) -> int:
        return len(self.action_mean)

    @property
    def proprio_dim(self) -> int:
        return len(self.proprio_mean)

    def to_json(self) -> dict[str, Any]:
        return encode(self)

    @staticmethod
    def from_json(d: object, where: str) -> Stats:
        """Saved stats (`where`: the file and key they came from). Raises RecordError."""
        return decode(Stats, d, where, DAMAGED_RUN)


def _rate(times: np.ndarray) -> float:
    if times.size < 2:
        return 0.0
    return float((times.size - 1) * NS / max(1, int(times[-1] - times[0])))


def compute_stats(eps: list[EpisodeArrays], cfg: TrainConfig, task: Task) -> Stats:
    """Mean/std of actions and proprio over all steps (std floored at 1e-3), and sizes."""
    acts = np.concatenate([e.actions for e in eps]).astype(np.float64)
    props = np.concatenate([e.proprio for e in eps]).astype(np.float64)
    horizon, stride = task_window(task, cfg.history_horizon_s, cfg.history_stride_s)
    if cfg.history_horizon_s is None and cfg.history_window == "data":
        horizon = data_horizon([(e.end_ns - e.start_ns) / NS for e in eps], stride)
    return Stats(
        action_mean=tuple(float(x) for x in acts.mean(0)),
        action_std=tuple(float(max(x, 1e-3)) for x in acts.std(0)),
        proprio_mean=tuple(float(x) for x in props.mean(0)),
        proprio_std=tuple(float(max(x, 1e-3)) for x in props.std(0)),
        task_dim=int(eps[0].task_vector.shape[0]),
        oracle_dim=int(eps[0].oracle.shape[1]) if cfg.needs.oracle else 0,
        max_keyframes=max(int(e.keyframes_ns.size) for e in eps) if cfg.needs.keyframes else 0,
        history_len=window_size(horizon, stride) if cfg.needs.window else 0,
        history_horizon_s=float(horizon),
        history_stride_s=float(stride),
        control_rate_hz=float(np.median([_rate(e.action_times) for e in eps])),
        obs_rate_hz=float(np.median([_rate(e.cameras[0].times_ns) for e in eps])),
    )


class TrainingDataset:
    """Index arrays over all samples; `__getitem__` returns small numpy records.

    Record fields (C cameras, T history slots, K keyframe slots, A action dims):
    `cur`: (C,) int64 global frame ids; `hist`: (T, C) ids, `hist_valid`: (T,) bool;
    `kf`: (K, C) ids, `kf_valid`: (K,) bool; `proprio`: (D,) float32 normalized;
    `actions`: (chunk, A) float32 normalized, `action_mask`: (chunk,) bool; `task`: (V,);
    `oracle`: (Do,); `past_actions`: (T, A) normalized (ptp).
    """

    def __init__(
        self, eps: list[EpisodeArrays], cfg: TrainConfig, task: Task, stats: Stats
    ) -> None:
        self.eps = eps
        self.cfg = cfg
        self.stats = stats
        self.n_cams = len(eps[0].cameras)
        self.size = cfg.image_size
        # Global frame ids: per camera, episode e's frames start at offsets[c][e].
        self.offsets = [
            np.cumsum([0] + [e.cameras[c].times_ns.size for e in eps]) for c in range(self.n_cams)
        ]
        self._a_mean = np.asarray(stats.action_mean, np.float32)
        self._a_std = np.asarray(stats.action_std, np.float32)
        self._p_mean = np.asarray(stats.proprio_mean, np.float32)
        self._p_std = np.asarray(stats.proprio_std, np.float32)
        horizon, stride = stats.history_horizon_s, stats.history_stride_s
        delta_ns = round(cfg.delta_s * NS)  # resolved by trainer.train.loop.with_latency
        T, K = stats.history_len, stats.max_keyframes
        rows: dict[str, list[np.ndarray]] = {
            k: []
            for k in (
                "ep",
                "cur",
                "act",
                "prop",
                "hist",
                "hist_valid",
                "hist_act",
                "kf",
                "kf_valid",
                "oracle",
            )
        }
        for ei, e in enumerate(eps):
            ts = e.cameras[0].times_ns
            ts = ts[ts <= e.action_times[-1]]  # a sample needs at least one future action
            n = ts.size
            rows["ep"].append(np.full(n, ei, np.int64))
            rows["cur"].append(
                np.stack([self._frame_ids(ei, c, ts) for c in range(self.n_cams)], 1)
            )
            rows["act"].append(np.searchsorted(e.action_times, ts, side="left"))
            rows["prop"].append(np.maximum(newest_at_or_before(e.proprio_times, ts), 0))
            hist = np.zeros((n, T, self.n_cams), np.int64)
            hv = np.zeros((n, T), bool)
            ha = np.zeros((n, T), np.int64)
            kf = np.zeros((n, K, self.n_cams), np.int64)
            kv = np.zeros((n, K), bool)
            for i, t in enumerate(ts):
                if T:
                    wt, wv = naive_window(int(t), horizon, stride, e.start_ns)
                    # Clamped times already point at the first frame: replicate padding.
                    hv[i] = wv if cfg.history_pad == "mask" else True
                    ha[i] = np.maximum(newest_at_or_before(e.action_times, wt), 0)
                    for c in range(self.n_cams):
                        hist[i, :, c] = self._frame_ids(ei, c, wt)
                if K:
                    ks = np.asarray(
                        latency_mask(e.keyframes_ns.tolist(), int(t), delta_ns), np.int64
                    )
                    kv[i, : ks.size] = True
                    for c in range(self.n_cams):
                        kf[i, : ks.size, c] = self._frame_ids(ei, c, ks)
                        kf[i, ks.size :, c] = self.offsets[c][ei]
            rows["hist"].append(hist)
            rows["hist_valid"].append(hv)
            rows["hist_act"].append(ha)
            rows["kf"].append(kf)
            rows["kf_valid"].append(kv)
            rows["oracle"].append(
                np.maximum(newest_at_or_before(e.oracle_times, ts), 0)
                if e.oracle_times.size
                else np.zeros(n, np.int64)
            )
        self.index = {k: np.concatenate(v) for k, v in rows.items()}
        if len(self) == 0:
            raise ValueError("no samples: the episodes have no frames before their last action")

    def _frame_ids(self, ei: int, c: int, times: np.ndarray) -> np.ndarray:
        cam = self.eps[ei].cameras[c].times_ns
        local = np.maximum(newest_at_or_before(cam, times), 0)
        return self.offsets[c][ei] + local

    def __len__(self) -> int:
        return int(self.index["ep"].shape[0])

    def __getitem__(self, i: int) -> dict[str, np.ndarray]:
        ix = self.index
        e = self.eps[int(ix["ep"][i])]
        a0 = int(ix["act"][i])
        chunk = self.cfg.chunk
        sl = np.arange(a0, a0 + chunk)
        mask = sl < e.actions.shape[0]
        acts = e.actions[np.minimum(sl, e.actions.shape[0] - 1)]
        rec = {
            "cur": ix["cur"][i],
            "hist": ix["hist"][i],
            "hist_valid": ix["hist_valid"][i],
            "kf": ix["kf"][i],
            "kf_valid": ix["kf_valid"][i],
            "proprio": (e.proprio[int(ix["prop"][i])] - self._p_mean) / self._p_std,
            "actions": (acts - self._a_mean) / self._a_std,
            "action_mask": mask,
            "task": e.task_vector,
            "oracle": e.oracle[int(ix["oracle"][i])] if e.oracle.size else np.zeros(0, np.float32),
            "past_actions": (e.actions[ix["hist_act"][i]] - self._a_mean) / self._a_std,
        }
        return rec

    def frame(self, c: int, gid: int) -> np.ndarray:
        """(S, S, 3) uint8 frame `gid` of camera `c`."""
        ei = int(np.searchsorted(self.offsets[c], gid, side="right")) - 1
        return self.eps[ei].cameras[c].frames[gid - int(self.offsets[c][ei])]

    def collate(self, items: list[dict[str, np.ndarray]]) -> Batch:
        """Stack records; load each distinct needed frame once per camera.

        `frames`: list over cameras of (U_c, S, S, 3) uint8 tensors; `cur` (B, C), `hist`
        (B, T, C), `kf` (B, K, C) are remapped to indices into them. Padding slots point at
        index 0 and are never loaded on their own.
        """

        def stack(k: str, dtype: type | None = None) -> torch.Tensor:
            a = np.stack([it[k] for it in items])
            return torch.from_numpy(a.astype(dtype) if dtype is not None else a)

        cur = np.stack([it["cur"] for it in items])
        hist = np.stack([it["hist"] for it in items])
        kf = np.stack([it["kf"] for it in items])
        hv = np.stack([it["hist_valid"] for it in items])[..., None]
        kv = np.stack([it["kf_valid"] for it in items])[..., None]
        frames = []
        cur_o, hist_o, kf_o = (np.zeros_like(a) for a in (cur, hist, kf))
        for c in range(self.n_cams):
            needed = np.concatenate([cur[:, c], hist[..., c][hv[..., 0]], kf[..., c][kv[..., 0]]])
            uniq = np.unique(needed)
            # Sorted unique ids: searchsorted maps every needed id to its slot; padding ids
            # land anywhere in range and are zeroed below.
            cur_o[:, c] = np.searchsorted(uniq, cur[:, c])
            hist_o[..., c] = np.minimum(np.searchsorted(uniq, hist[..., c]), uniq.size - 1)
            kf_o[..., c] = np.minimum(np.searchsorted(uniq, kf[..., c]), uniq.size - 1)
            frames.append(torch.from_numpy(np.stack([self.frame(c, int(g)) for g in uniq])))
        return Batch(
            frames=frames,
            cur=torch.from_numpy(cur_o),
            hist=torch.from_numpy(np.where(hv, hist_o, 0)),
            hist_valid=stack("hist_valid"),
            kf=torch.from_numpy(np.where(kv, kf_o, 0)),
            kf_valid=stack("kf_valid"),
            proprio=stack("proprio", np.float32),
            task=stack("task", np.float32),
            oracle=stack("oracle", np.float32),
            actions=stack("actions", np.float32),
            action_mask=stack("action_mask"),
            past_actions=stack("past_actions", np.float32),
        )


class BatchPlan:
    """Deterministic data order: batch `step` is a pure function of (seed, step).

    Epoch e shuffles all samples with a generator seeded by (seed, e); batches are
    consecutive slices (the tail that does not fill a batch is dropped, or the epoch is
    tiled when the dataset is smaller than a batch). A resumed run therefore sees exactly
    the batches an uninterrupted run would, without saving sampler state. With DDP, rank r
    takes every `world`-th sample of the global batch.

    `group` > 1 (with `episode_of`, (N,) episode index per sample) draws samples in runs
    of `group` from one episode: each episode's samples are shuffled and cut into runs,
    and the runs are shuffled. Samples of one episode share its keyframes, so a batch
    holds fewer distinct keyframe images to encode (bpp's cost), at the price of more
    correlated samples per batch.
    """

    def __init__(
        self,
        n: int,
        batch_size: int,
        seed: int,
        rank: int = 0,
        world: int = 1,
        episode_of: np.ndarray | None = None,
        group: int = 1,
    ) -> None:
        self.n, self.batch_size, self.seed, self.rank, self.world = n, batch_size, seed, rank, world
        self.group = max(1, group)
        self.episode_of = episode_of
        self.per_epoch = max(1, n // batch_size)
        self._epoch: tuple[int, np.ndarray] | None = None

    def _order(self, epoch: int) -> np.ndarray:
        rng = np.random.default_rng([self.seed, epoch])
        if self.group == 1 or self.episode_of is None:
            return rng.permutation(self.n)
        runs: list[np.ndarray] = []
        for e in np.unique(self.episode_of):
            idx = rng.permutation(np.flatnonzero(self.episode_of == e))
            runs.extend(idx[i : i + self.group] for i in range(0, idx.size, self.group))
        return np.concatenate([runs[i] for i in rng.permutation(len(runs))])

    def global_batch(self, step: int) -> np.ndarray:
        epoch, j = divmod(step, self.per_epoch)
        if self._epoch is None or self._epoch[0] != epoch:
            perm = self._order(epoch)
            if perm.size < self.batch_size:
                perm = np.resize(perm, self.batch_size)
            self._epoch = (epoch, perm)
        return self._epoch[1][j * self.batch_size : (j + 1) * self.batch_size]

    def batch(self, step: int) -> np.ndarray:
        return self.global_batch(step)[self.rank :: self.world]
