"""The training loop: AdamW, warm-up + cosine LR, EMA, logging, checkpoints, exact resume.

Exactness: the batch of step s is a pure function of (seed, s) (`BatchPlan`), the LR a pure
function of s (`lr_at`), and the diffusion noise, timesteps and dropout are drawn from RNGs
seeded by (seed, s, rank) at the start of each step. A resumed run restores model, EMA,
optimizer and step from the checkpoint and so repeats, bit for bit, what an uninterrupted
run computes. The global torch RNG state is saved too (for anything outside the step).

Non-finite guard: a batch, loss, gradient or weight that is NaN/inf (or weights beyond
`MAX_ABS_WEIGHT`, which is how lr = 1e6 shows after one update) raises `NonFiniteError`
within the step it happens; the CLI exits with code 3 and nothing is saved from that step.

The run folder is held by one trainer for the whole run and a trained run in it is only
ever continued (`trainer.train.run_folder`); SIGTERM/SIGINT stop at a step boundary with a
checkpoint of that step (`trainer.train.preempt`); a write that fails (disk full) stops the run
with `RunWriteError`, the previous checkpoint intact.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import sys
import time
from collections.abc import Generator, Mapping
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn.parallel import DistributedDataParallel

from data_schemas.errors import BppError
from data_schemas.progress import Progress
from data_schemas.readers import discover_items, format_of, open_episode
from data_schemas.tasks import Task
from trainer.core import ddp
from trainer.core.batch import FLOAT_KEYS, Batch, to_device
from trainer.core.checkpoint import (
    INDEX,
    CheckpointError,
    NonFiniteError,
    atomic_bytes,
    flatten_optimizer,
    load_checkpoint,
    read_index,
    rng_state,
    save_checkpoint,
    set_rng_state,
    unflatten_optimizer,
    write_failure,
)
from trainer.core.config import TrainConfig
from trainer.core.experiment_log import ExperimentLog, open_log
from trainer.core.history import default_latency
from trainer.data.cache_fill import Prefill, fill
from trainer.data.dataset import BatchPlan, Stats, TrainingDataset, compute_stats
from trainer.data.episodes import (
    DatasetError,
    EpisodeArrays,
    check_dims,
    choose_cameras,
    load_episode,
    with_sources,
)
from trainer.data.frame_cache import default_cache_dir
from trainer.data.sources import AmbiguousStream
from trainer.data.summary import start_summary
from trainer.policy.diffusion import Diffusion, Ema
from trainer.policy.encoder_init import apply_encoder_init, trainable
from trainer.policy.model import Policy
from trainer.train.metrics import append_row, open_metrics, plot_loss, trim_metrics
from trainer.train.preempt import Interrupted, StopRequest, agreed_signal, ignore_in_worker
from trainer.train.run_folder import check_resume_stop, claim_all_ranks
from trainer.train.validation import chunk_error, ema_copy

log = logging.getLogger(__name__)

EXIT_NONFINITE = 3
MAX_ABS_WEIGHT = 1e4


def lr_at(step: int, cfg: TrainConfig) -> float:
    """Linear warm-up to `cfg.lr` over `warmup_steps`, then cosine decay to min_lr_ratio*lr."""
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    span = max(1, cfg.steps - cfg.warmup_steps)
    progress = min(1.0, (step - cfg.warmup_steps) / span)
    floor = cfg.lr * cfg.min_lr_ratio
    return floor + 0.5 * (cfg.lr - floor) * (1 + math.cos(math.pi * progress))


def step_seed(seed: int, step: int, rank: int) -> int:
    return int(np.random.default_rng([seed, step, rank, 7]).integers(0, 2**62))


def resolve_device(cfg: TrainConfig, local_rank: int = 0) -> torch.device:
    if cfg.device == "auto":
        return torch.device(f"cuda:{local_rank}" if torch.cuda.is_available() else "cpu")
    return torch.device(cfg.device)


def use_bf16(cfg: TrainConfig, device: torch.device) -> bool:
    return cfg.precision == "bf16" or (cfg.precision == "auto" and device.type == "cuda")


def autocast(device: torch.device, on: bool) -> Any:
    return torch.autocast(device.type, dtype=torch.bfloat16) if on else nullcontext()


def build_dataset(
    paths: list[Path],
    cfg: TrainConfig,
    task: Task,
    cache_dir: Path,
    stats: Stats | None = None,
    cameras: tuple[str, ...] | None = None,
) -> tuple[TrainingDataset, tuple[str, ...]]:
    """Episodes under `paths` as one dataset (frames cached under `cache_dir`)."""
    ds, _, cameras = build_datasets(
        paths, cfg.replace(val_fraction=0.0), task, cache_dir, stats, cameras
    )
    return ds, cameras


def build_datasets(
    paths: list[Path],
    cfg: TrainConfig,
    task: Task,
    cache_dir: Path,
    stats: Stats | None = None,
    cameras: tuple[str, ...] | None = None,
    strict: bool = False,
    skipped: list[str] | None = None,
) -> tuple[TrainingDataset, TrainingDataset | None, tuple[str, ...]]:
    """Training and held-out datasets (`cfg.val_fraction` of the episodes, evenly spread;
    None when that is no episode). Statistics come from the training episodes only.
    `strict`: an episode that cannot be used is an error instead of skipped (`skipped`
    gets one line per skipped episode). The datasets' config records the latency and the
    action/proprio topics picked."""
    eps, cameras = load_episodes(paths, cfg, task, cache_dir, cameras, strict, skipped=skipped)
    cfg = with_sources(with_latency(cfg, eps), eps[0].sources)
    val_ix = set(heldout_indices(len(eps), cfg.val_fraction, cfg.val_episodes))
    if cfg.val_episodes is not None and len(val_ix) < cfg.val_episodes:
        print(
            f"bpp-train: --val-episodes {cfg.val_episodes}: holding out {len(val_ix)} of "
            f"{len(eps)} episodes (at least one must train)",
            file=sys.stderr,
        )
    train_eps = [e for i, e in enumerate(eps) if i not in val_ix]
    val_eps = [e for i, e in enumerate(eps) if i in val_ix]
    stats = stats or compute_stats(train_eps, cfg, task)
    val = TrainingDataset(val_eps, cfg, task, stats) if val_eps else None
    return TrainingDataset(train_eps, cfg, task, stats), val, cameras


def with_latency(cfg: TrainConfig, eps: list[EpisodeArrays]) -> TrainConfig:
    """`cfg` with an unset `latency_s` resolved from the episodes' labeling backends (said
    on stderr for bpp, where it matters); a given latency is kept."""
    if cfg.latency_s is not None:
        return cfg
    labelers = {(e.label_backend, e.label_server) for e in eps if e.label_backend}
    backends = sorted({b for b, _ in labelers})
    delta = default_latency(list(labelers))
    if cfg.needs.keyframes:
        print(
            f"bpp-train: keyframe latency {delta:g} s (labeled by {', '.join(backends) or '?'}"
            f"{'; local detectors answer in ms' if delta == 0 else '; a remote VLM'}); "
            "pass --latency S to train for another detector",
            file=sys.stderr,
        )
    return cfg.replace(latency_s=delta)


def heldout_indices(n: int, fraction: float, count: int | None = None) -> list[int]:
    """`count` (else `floor(n * fraction)`) episode indices spread evenly over [0, n), at
    most n - 1 of them; none if n < 2."""
    k = (count if count is not None else int(n * fraction)) if n >= 2 else 0
    k = min(k, n - 1)  # always keep one episode to train on
    return sorted({round(float(x)) for x in np.linspace(0, n - 1, k)}) if k > 0 else []


def load_episodes(
    paths: list[Path],
    cfg: TrainConfig,
    task: Task,
    cache_dir: Path,
    cameras: tuple[str, ...] | None = None,
    strict: bool = False,
    found_under: dict[Path, Path] | None = None,
    skipped: list[str] | None = None,
    prog: str = "bpp-train",
) -> tuple[list[EpisodeArrays], tuple[str, ...]]:
    """Every readable episode under `paths`, as arrays; bad ones are reported one line each
    and skipped, with a count at the end ("N of M episodes skipped"); `strict` makes any
    bad episode a DatasetError (after all are reported). `found_under`: the folder each episode
    of `paths` was first found under (what --sidecars mirrors), for episodes named one by
    one that were found under a folder before (a run's held-out episodes). `skipped` gets
    the line of each episode skipped. Two candidate action or proprio topics and no flag
    (`AmbiguousStream`) stop the run instead. `prog`: the command its lines name (another
    than bpp-train reads a trained run's topics, and its errors say so)."""
    # A PATH the user named that does not exist is a typo, not a smaller dataset: refuse.
    missing = next((p for p in paths if not p.exists() and format_of(p) is None), None)
    if missing is not None:
        raise DatasetError(f"{missing}: no such file or folder; check the PATH")
    found = discover_items(paths)
    for msg in found.problems:  # a path or folder that cannot be searched: one warning each
        log.warning(msg)
    # each episode with the PATH it was found under: sidecars under --sidecars mirror it
    roots = dict(found.episodes) | (found_under or {})
    eps_paths = list(roots)
    if not eps_paths:
        why = f"; {found.problems[0]}" if found.problems else ""
        raise DatasetError(
            f"{', '.join(map(str, paths))}: no episodes found "
            f"(MCAP, ROS 1/2 bags, ALOHA HDF5, LeRobot){why}"
        )
    eps: list[EpisodeArrays] = []
    errors: list[str] = []
    every, worker = max(1, len(eps_paths) // 20), os.environ.get("RANK", "0") != "0"
    if cameras is None:
        cameras = _first_cameras(eps_paths, cfg.cameras)
    # The first run over a dataset decodes every frame into the cache: minutes, spread over
    # --num-workers processes; then the load below finds the frames cached.
    pre = (
        fill(eps_paths, cameras, cfg.image_size, cache_dir, cfg.num_workers, prog, worker)
        if cameras is not None
        else Prefill({}, 0)
    )
    # A log file gets a line every ~5% of the episodes (a terminal a bar).
    progress = Progress(prog, len(eps_paths), "episode", every=every, quiet=worker)
    built = pre.decoded
    for p in eps_paths:
        # The episode boundary: one bad episode is reported and skipped, the rest train.
        try:
            if cameras is None:  # no episode gave cameras: this one reports why
                with open_episode(p) as first:
                    cameras = choose_cameras(first, cfg.cameras)
            sidecar_dir = Path(cfg.sidecar_dir) if cfg.sidecar_dir else None
            eps.append(
                load_episode(
                    p,
                    task,
                    cfg.method,
                    cameras,
                    cfg.image_size,
                    cache_dir,
                    sidecar_dir,
                    roots[p],
                    cfg.action_topic,
                    cfg.proprio_topic,
                    like=eps[0].sources if eps else None,
                    sha256=pre.shas.get(p),
                    from_run=prog != "bpp-train",
                )
            )
            built += any(c.built for c in eps[-1].cameras)
        except AmbiguousStream:
            raise  # a choice for the user to make, not a bad episode
        except BppError as e:
            errors.append(str(e))
            print(f"{'unusable' if strict else 'skipping'}: {e}", file=sys.stderr)
        progress.update(1, f"loaded, {built} decoded into the frame cache")
    progress.close()
    if skipped is not None:
        skipped.extend(errors)
    if not eps or cameras is None:
        raise DatasetError(f"no usable episodes ({len(errors)} skipped); first: {errors[0]}")
    if errors:
        counted = f"{len(errors)} of {len(eps_paths)} episodes"
        if strict:
            raise DatasetError(
                f"{counted} unusable (first: {errors[0]}); --strict allows none: fix or "
                "remove them, or train without --strict to skip them"
            )
        print(f"{prog}: {counted} skipped (first: {errors[0]})", file=sys.stderr)
    check_dims(eps)
    return eps, cameras


def _first_cameras(paths: list[Path], override: tuple[str, ...]) -> tuple[str, ...] | None:
    """The cameras of the first readable episode (`override`, the --camera flags, checked
    against it); None when none is readable (the load reports each)."""
    for p in paths:
        try:
            with open_episode(p) as first:
                return choose_cameras(first, override)
        except AmbiguousStream:
            raise
        except BppError:
            continue
    return None


class Trainer:
    """Model, EMA, optimizer and one `step(batch)`; used by `train` and the benchmark."""

    def __init__(
        self,
        cfg: TrainConfig,
        stats: Stats,
        n_cams: int,
        device: torch.device,
        info: ddp.DistInfo | None = None,
        cameras: tuple[str, ...] = (),
    ) -> None:
        self.cfg, self.stats, self.device = cfg, stats, device
        self.info = info or ddp.DistInfo()
        torch.manual_seed(cfg.seed)
        self.model = Policy(cfg, stats, n_cams).to(device)
        apply_encoder_init(self.model, cfg, cameras)
        self.ema = Ema(self.model, cfg.ema_decay)
        self.opt = torch.optim.AdamW(
            trainable(self.model), lr=cfg.lr, weight_decay=cfg.weight_decay
        )
        self.diffusion = Diffusion(cfg.diffusion_steps, cfg.prediction)
        self.bf16 = use_bf16(cfg, device)
        self.net: nn.Module = self.model
        if self.info.enabled:
            self.net = DistributedDataParallel(
                self.model, device_ids=[device.index] if device.type == "cuda" else None
            )

    def step(self, batch: Batch, step: int) -> dict[str, float]:
        """One optimizer update on `batch` (already on the device). Returns its metrics."""
        cfg = self.cfg
        seed = step_seed(cfg.seed, step, self.info.rank)
        torch.manual_seed(seed)  # dropout
        gen = torch.Generator().manual_seed(seed)
        bad_batch = next((k for k in FLOAT_KEYS if not bool(torch.isfinite(batch[k]).all())), None)
        # PTP denoises the past actions at the history slots jointly with the chunk.
        n_past = self.model.n_past
        x0, action_mask = batch["actions"], batch["action_mask"]
        if n_past:
            x0 = torch.cat([batch["past_actions"], x0], 1)
        B = x0.shape[0]
        noise = torch.randn(x0.shape, generator=gen).to(self.device)
        k = torch.randint(0, self.diffusion.steps, (B,), generator=gen).to(self.device)
        noisy = self.diffusion.add_noise(x0, noise, k)
        target = self.diffusion.target(x0, noise)
        lr = lr_at(step, cfg)
        for g in self.opt.param_groups:
            g["lr"] = lr
        self.net.train()
        with autocast(self.device, self.bf16):
            out = self.net(batch, noisy, k)
        loss_diff = self.diffusion.loss(out[:, n_past:], target[:, n_past:], action_mask)
        loss = loss_diff
        loss_ptp = torch.zeros((), device=self.device)
        if n_past:
            loss_ptp = self.diffusion.loss(out[:, :n_past], target[:, :n_past], batch["hist_valid"])
            loss = loss + cfg.ptp_weight * loss_ptp
        flags = torch.stack(
            [
                loss.detach().float(),
                loss_diff.detach().float(),
                loss_ptp.detach().float(),
                torch.tensor(float(bad_batch is not None), device=self.device),
            ]
        )
        flags = ddp.all_reduce_sum(self.info, flags) / self.info.world
        if bad_batch is not None or flags[3] > 0:
            raise NonFiniteError(
                f"step {step}: the batch has NaN/inf in {bad_batch or 'a rank'}; "
                "check the episodes' actions and joint states"
            )
        if not bool(torch.isfinite(flags[0])):
            raise NonFiniteError(
                f"step {step}: loss is {float(flags[0])}; lower --lr or check the data"
            )
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        max_norm = cfg.grad_clip if cfg.grad_clip > 0 else float("inf")
        gnorm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), max_norm)
        if not bool(torch.isfinite(gnorm)):
            raise NonFiniteError(
                f"step {step}: gradient norm is {float(gnorm)}; lower --lr or check the data"
            )
        self.opt.step()
        with torch.no_grad():
            params = [p.detach() for p in self.model.parameters()]
            wmax = torch.stack(torch._foreach_norm(params, float("inf"))).max()
        if not bool(torch.isfinite(wmax)) or float(wmax) > MAX_ABS_WEIGHT:
            raise NonFiniteError(
                f"step {step}: weights diverged (max |w| = {float(wmax):.3g}) "
                f"at lr {lr:.3g}; lower --lr"
            )
        self.ema.update(self.model)
        return {
            "loss": float(flags[0]),
            "loss_diffusion": float(flags[1]),
            "loss_ptp": float(flags[2]),
            "lr": lr,
            "grad_norm": float(gnorm),
        }

    def state(
        self,
    ) -> tuple[
        dict[str, torch.Tensor],
        dict[str, torch.Tensor],
        dict[str, torch.Tensor],
        list[dict[str, Any]],
    ]:
        opt_t, groups = flatten_optimizer(self.opt.state_dict())
        return self.model.state_dict(), self.ema.shadow, opt_t, groups

    def restore(self, run_dir: Path) -> dict[str, Any]:
        ck = load_checkpoint(run_dir)
        self.model.load_state_dict(ck.model)
        self.ema.shadow = {k: v.to(self.device) for k, v in ck.ema.items()}
        self.ema.updates = int(ck.meta.get("ema_updates", 0))
        self.opt.load_state_dict(
            unflatten_optimizer(
                {
                    k: v.to(self.device) if not k.endswith(".step") else v
                    for k, v in ck.optimizer.items()
                },
                ck.meta["optimizer_groups"],
            )
        )
        set_rng_state(ck.meta["rng"])
        return ck.meta


def _batches(
    ds: TrainingDataset, plan: BatchPlan, start: int, stop: int, workers: int
) -> Generator[Batch, None, None]:
    """Collated batches for steps [start, stop) in plan order."""
    if workers <= 0:
        for s in range(start, stop):
            yield ds.collate([ds[int(i)] for i in plan.batch(s)])
        return
    sampler = [plan.batch(s).tolist() for s in range(start, stop)]
    loader: torch.utils.data.DataLoader[Any] = torch.utils.data.DataLoader(
        ds,  # type: ignore[arg-type]
        batch_sampler=sampler,
        collate_fn=ds.collate,
        num_workers=workers,
        persistent_workers=False,
        worker_init_fn=ignore_in_worker,
    )
    yield from loader


@dataclass(frozen=True)
class RunResult:
    step: int
    last_loss: float
    #: False when a resumed run was already at its last step (nothing trained or written).
    trained: bool = True


#: The run's schedule, which a resume keeps unless the user sets it again (`overrides`).
RESUMABLE = frozenset({"steps", "log_every", "ckpt_every"})
#: Where this invocation runs: always this invocation's. Everything else is the saved run's.
MACHINE = ("num_workers", "device")


def train(
    paths: list[Path],
    cfg: TrainConfig,
    task: Task,
    run_dir: Path,
    resume: bool = False,
    stop_at: int | None = None,
    overrides: Mapping[str, Any] | None = None,
    strict: bool = False,
    signals: StopRequest | None = None,
    log: str = "none",
) -> RunResult:
    """Train (or continue) a run in `run_dir`. `log`: an experiment logger besides
    metrics.jsonl (`trainer.core.experiment_log`). On resume, the `RESUMABLE` fields set in
    `overrides` (the flags the user typed, a partial mapping; None: all of them, for a
    caller that built `cfg` itself) and the `MACHINE` ones come from `cfg`, the rest from
    the saved run. `strict`: refuse the run if any episode cannot be used. `signals`: the
    signals seen (`trainer.train.preempt.stop_signals`); a signal during the steps ends the run
    with a checkpoint of the step and `Interrupted`. Raises BppError/NonFiniteError/
    Interrupted."""
    probe = resolve_device(cfg)
    info = ddp.init(probe.type)
    try:
        with claim_all_ranks(run_dir, resume, info, resolve_device(cfg, info.local_rank)):
            return _train(
                paths, cfg, task, run_dir, resume, stop_at, info, overrides, strict, signals, log
            )
    finally:
        ddp.shutdown(info)


def _train(
    paths: list[Path],
    cfg: TrainConfig,
    task: Task,
    run_dir: Path,
    resume: bool,
    stop_at: int | None,
    info: ddp.DistInfo,
    overrides: Mapping[str, Any] | None,
    strict: bool,
    signals: StopRequest | None,
    log: str = "none",
) -> RunResult:
    device = resolve_device(cfg, info.local_rank)
    if cfg.batch_size % info.world:
        raise BppError(f"--batch-size {cfg.batch_size} must divide by the {info.world} processes")
    stats: Stats | None = None
    cameras: tuple[str, ...] | None = None
    if resume:
        cfg, stats, cameras, saved_step = _resumed(run_dir, cfg, overrides)
        # Before anything is written: a run cannot train back to an earlier step.
        check_resume_stop(run_dir, saved_step, cfg.steps, "--steps")
        if stop_at is not None:
            check_resume_stop(run_dir, saved_step, stop_at, "--stop-at")
        if min(cfg.steps, stop_at if stop_at is not None else cfg.steps) == saved_step:
            return RunResult(step=saved_step, last_loss=float("nan"), trained=False)
    cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else default_cache_dir(run_dir)
    if not info.is_main:
        ddp.barrier(info)  # rank 0 builds the frame cache first
    skipped: list[str] = []
    ds, val_ds, cameras = build_datasets(
        paths, cfg, task, cache_dir, stats, cameras, strict, skipped
    )
    if info.is_main:
        ddp.barrier(info)
        print(start_summary(ds, val_ds, skipped, cache_dir), flush=True)
    cfg = ds.cfg  # latency resolved from the sidecars when not given
    trainer = Trainer(cfg, ds.stats, len(cameras), device, info, cameras)
    start, time_offset = 0, 0.0
    if resume:
        meta = trainer.restore(run_dir)
        start, time_offset = int(meta["step"]), float(meta.get("time_s", 0.0))
    stop = min(cfg.steps, stop_at) if stop_at is not None else cfg.steps
    run = _Run(run_dir, task, info, device, trainer, ds, val_ds, cameras, paths=tuple(paths))
    if info.is_main:
        try:
            run.write_config()
            if resume:
                trim_metrics(run.metrics_path, start)
            elif run.metrics_path.exists():
                run.metrics_path.unlink()
        except OSError as e:
            raise write_failure(run_dir, "config.json and metrics.jsonl", e) from None
    run.xlog = open_log(log, run_dir, cfg.to_json()) if info.is_main else None
    try:
        last = run.fit(start, stop, time_offset, signals)
    finally:
        if run.xlog is not None:
            run.xlog.close()
    return RunResult(step=stop, last_loss=last["loss"])


def _resumed(
    run_dir: Path, cfg: TrainConfig, overrides: Mapping[str, Any] | None
) -> tuple[TrainConfig, Stats, tuple[str, ...], int]:
    """The config, stats and cameras of the run saved in `run_dir`, with the `MACHINE`
    settings and those `RESUMABLE` ones set in `overrides` (typed by the user, not given by
    a preset; None: all of them) taken from `cfg`: a bare resume continues the run's own
    schedule. Also the step of the saved checkpoint."""
    meta = read_index(run_dir)
    saved = TrainConfig.from_json(meta.get("config"), f"{run_dir / INDEX}: config")
    if (saved.method, saved.task) != (cfg.method, cfg.task):
        raise BppError(
            f"{run_dir}: holds a {saved.method} run of {saved.task}, not "
            f"{cfg.method} of {cfg.task}; pass the same --method/--task or "
            "another --out"
        )
    typed = RESUMABLE if overrides is None else RESUMABLE & overrides.keys()
    cfg = saved.replace(**{name: getattr(cfg, name) for name in (*MACHINE, *typed)})
    stats = Stats.from_json(meta.get("stats"), f"{run_dir / INDEX}: stats")
    step = meta.get("step")
    if not isinstance(step, int) or step < 0:
        raise CheckpointError(f"{run_dir / INDEX}: bad step {step!r}")
    return cfg, stats, tuple(meta["cameras"]), step


@dataclass
class _Run:
    """One training run's steps, metrics, held-out validation and checkpoints. Files are
    written by the main process only."""

    run_dir: Path
    task: Task
    info: ddp.DistInfo
    device: torch.device
    trainer: Trainer
    ds: TrainingDataset
    val_ds: TrainingDataset | None
    cameras: tuple[str, ...]
    #: The latest held-out chunk error (`val_chunk_mae`), for the progress lines.
    last_val: float | None = None
    #: The PATHs the run was given (config.json keeps them for `bpp-train --config`).
    paths: tuple[Path, ...] = ()
    #: TensorBoard or W&B, when asked for (`--log`): gets each metrics row too.
    xlog: ExperimentLog | None = None

    @property
    def cfg(self) -> TrainConfig:
        return self.ds.cfg

    @property
    def metrics_path(self) -> Path:
        return self.run_dir / "metrics.jsonl"

    def record(self) -> dict[str, Any]:
        """What config.json and every checkpoint's meta begin with."""
        return {
            "config": self.cfg.to_json(),
            "stats": self.ds.stats.to_json(),
            "cameras": list(self.cameras),
            "task": self.task.name,
        }

    def write_config(self) -> None:
        from trainer.core.provenance import code_version

        doc = {**self.record(), "episodes": [str(e.path) for e in self.ds.eps]}
        # What `bpp-eval RUN --offline` scores by default (absolute: found from any folder).
        doc["val_episodes"] = [
            {"path": os.path.abspath(e.path), "sha256": e.sha256, "root": os.path.abspath(e.root)}
            for e in (self.val_ds.eps if self.val_ds is not None else [])
        ]
        doc["paths"] = [os.path.abspath(p) for p in self.paths]  # rerun from any folder
        doc["code"] = code_version()  # which code trained it (commit, source digest)
        atomic_bytes(self.run_dir / "config.json", (json.dumps(doc, indent=1) + "\n").encode())

    def validate(self, step: int, elapsed: float) -> None:
        """Append the held-out chunk error at `step` to metrics.jsonl (main process)."""
        if not self.info.is_main or self.val_ds is None:
            return
        t = self.trainer
        m = ema_copy(t.model, t.ema)
        err = chunk_error(m, t.diffusion, self.val_ds, self.cfg.inference_steps, self.device)
        row = {"step": step, "kind": "val", **err, "time_s": round(elapsed, 4)}
        with open(self.metrics_path, "a") as f:
            f.write(json.dumps(row) + "\n")
        self.last_val = err["val_chunk_mae"]
        if self.xlog is not None:
            self.xlog.scalars(step, {f"val/{k}": v for k, v in err.items()})

    def checkpoint(self, step: int, elapsed: float) -> None:
        """Validate, save the checkpoint of `step` and plot (main process). A failed write
        raises RunWriteError with the previous checkpoint intact."""
        if not self.info.is_main:
            return
        try:
            self._checkpoint(step, elapsed)
        except OSError as e:
            raise write_failure(self.run_dir, f"the checkpoint at step {step}", e) from None

    def _checkpoint(self, step: int, elapsed: float) -> None:
        self.validate(step, elapsed)
        cfg, t = self.cfg, self.trainer
        model_sd, ema_sd, opt_t, groups = t.state()
        meta = {
            **self.record(),
            "optimizer_groups": groups,
            "ema_updates": t.ema.updates,
            "rng": rng_state(),
            "time_s": elapsed,
            "data_order": {
                "kind": "BatchPlan/1",
                "seed": cfg.seed,
                "batch_size": cfg.batch_size,
                "n_samples": len(self.ds),
                "world": self.info.world,
                "episode_group": cfg.episode_group,
            },
            "episodes": [{"path": str(e.path), "sha256": e.sha256} for e in self.ds.eps],
        }
        save_checkpoint(self.run_dir, step, model_sd, ema_sd, opt_t, meta)
        plot_loss(self.run_dir)

    def _progress_note(self, last: dict[str, float]) -> str:
        """What a progress line says of the step: loss, LR and the held-out error once
        measured (at checkpoints)."""
        note = f"loss {last['loss']:.4f} lr {last['lr']:.2e}"
        if self.last_val is not None:
            note += f" val_chunk_mae {self.last_val:.4g}"
        return note

    def fit(
        self, start: int, stop: int, time_offset: float, signals: StopRequest | None = None
    ) -> dict[str, float]:
        """Steps [start, stop): metrics every `log_every`, a checkpoint every `ckpt_every`
        and at the end. `time_offset`: seconds trained before `start`. A signal noted in
        `signals` ends the run after the step it came in, with a checkpoint of that step
        (`Interrupted`). Returns the last step's metrics."""
        cfg, info = self.cfg, self.info
        plan = BatchPlan(
            len(self.ds),
            cfg.batch_size,
            cfg.seed,
            info.rank,
            info.world,
            episode_of=self.ds.index["ep"],
            group=cfg.episode_group,
        )
        t0 = time.perf_counter()
        last = {"loss": float("nan")}
        # A bar on a terminal; in a log file one line per metrics row (`log_every`).
        bar = Progress("bpp-train", stop, "step", every=0, start=start, quiet=not info.is_main)
        mark_t, mark_step = t0, start
        saved, done, stopped_by = start, start, None
        batches = _batches(self.ds, plan, start, stop, cfg.num_workers)
        deferred = signals.deferred() if signals is not None else nullcontext()
        metrics = open_metrics(self.run_dir) if info.is_main else nullcontext()
        with deferred, contextlib.closing(batches), metrics as mf:
            for step, batch in enumerate(batches, start):
                last = self.trainer.step(to_device(batch, self.device), step)
                bar.update(1)
                done = step + 1
                if info.is_main and (step % cfg.log_every == 0 or done == stop):
                    now = time.perf_counter()
                    rate = (done - mark_step) * cfg.batch_size / max(now - mark_t, 1e-9)
                    mark_t, mark_step = now, done
                    row = {
                        "step": step,
                        **last,
                        "time_s": round(time_offset + now - t0, 4),
                        "samples_per_s": round(rate, 2),
                    }
                    assert mf is not None
                    append_row(mf, self.run_dir, row)
                    bar.report(self._progress_note(last))
                    if self.xlog is not None:
                        scalars = {f"train/{k}": v for k, v in row.items() if k != "step"}
                        self.xlog.scalars(step, scalars)
                if done % cfg.ckpt_every == 0 and done != stop:
                    self.checkpoint(done, time_offset + time.perf_counter() - t0)
                    saved = done
                stopped_by = agreed_signal(signals, info, self.device)
                if stopped_by is not None:
                    break
            bar.close()
            if done > saved:  # the end, or the step a signal came in
                self.checkpoint(done, time_offset + time.perf_counter() - t0)
            stopped_by = stopped_by or agreed_signal(signals, info, self.device)
        if stopped_by is not None:
            raise Interrupted(stopped_by, done)
        return last
