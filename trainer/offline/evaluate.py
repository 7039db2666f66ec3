"""Offline evaluation of a trained run on recorded episodes, no simulator:
`bpp-eval RUN --offline [DATA...]`.

`offline_evaluate(run_dir, settings)` loads the run's EMA policy, the episodes
(`trainer.offline.data`: by default the run's own held-out episodes), and at up to
`settings.samples` sample times spread evenly over them (each a frame time of the first
camera, as in training) samples the policy's action chunk the way inference does (DDIM,
the run's `inference_steps`, a fixed seed: the same run, data and seed give the same
numbers). It scores (`trainer.offline.report`):

- the chunk error against the recorded chunk: `mae`, `rmse` in the action stream's units,
  `mae_std` in the training set's action standard deviations, per dim and per chunk step;
- the same within `keyframe_window_s` of a keyframe (the sidecars' keyframe times) and
  elsewhere;
- a memory probe: the chunk sampled again from the same noise with the memory blanked
  (no keyframes for bpp; a window showing only the current frame for naive/ptp; nothing
  for current/oracle, whose change is 0 by construction) - how much the memory moves the
  prediction, and the error without it.

bpp samples see the keyframes latency-masked with the run's training Δ (the matched
setting, as bpp-train's samples). Writes the JSON (`settings.out`, default
RUN/offline_eval.json, schema `bpp.offline_eval/1`) and a PNG beside it.
"""

from __future__ import annotations

import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from trainer.data.episodes import EpisodeArrays
from trainer.evaluation.eval_choices import DEFAULT_KEYFRAME_WINDOW_S, DEFAULT_OFFLINE_SAMPLES
from trainer.offline.data import (
    OfflineError,
    Source,
    capped,
    check_run_folder,
    data_source,
    display,
    episode_keyframes,
    heldout_source,
    load_source,
    run_task,
    trained_shas,
)
from trainer.offline.metrics import spread_indices
from trainer.offline.plot import PlotData, plot_offline
from trainer.offline.predict import BATCH, Chunks, memory_removed, predict_chunks
from trainer.offline.report import build_report, episode_rows, per_sample, seconds

SCHEMA = "bpp.offline_eval/1"

__all__ = ["SCHEMA", "OfflineError", "OfflineSettings", "offline_evaluate"]


@dataclass(frozen=True)
class OfflineSettings:
    """The `bpp-eval --offline` flags, resolved."""

    #: Episodes or folders to score; empty: the run's held-out episodes.
    data: tuple[Path, ...] = ()
    #: Sidecar folder as in `bpp-train --sidecars`; None: beside DATA's episodes, or where
    #: the run read its held-out episodes' sidecars.
    sidecar_dir: Path | None = None
    #: Sample times to score, at most (evenly spread).
    samples: int = DEFAULT_OFFLINE_SAMPLES
    #: "Near a keyframe": within this many seconds of one.
    keyframe_window_s: float = DEFAULT_KEYFRAME_WINDOW_S
    #: Seed of the sampler's noise.
    seed: int = 0
    #: JSON path; None: RUN/offline_eval.json. The PNG goes beside it (same stem).
    out: Path | None = None
    #: torch device.
    device: str = "cpu"


def default_out(run_dir: Path) -> Path:
    return run_dir / "offline_eval.json"


def offline_evaluate(run_dir: Path, settings: OfflineSettings) -> dict[str, Any]:
    """Score the run in `run_dir` offline; writes the JSON and PNG and returns the JSON's
    content. Raises BppError (OfflineError, DatasetError, CheckpointError) with the fix."""
    import torch

    from trainer.core.checkpoint import read_index
    from trainer.core.provenance import code_version
    from trainer.data.dataset import TrainingDataset
    from trainer.data.frame_cache import default_cache_dir
    from trainer.policy.loaded import load_policy

    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    check_run_folder(run_dir)
    policy = load_policy(run_dir, device=settings.device)
    cfg, stats, pc = policy.train_cfg, policy.stats, policy.config
    task = run_task(cfg.task)
    source: Source = (
        data_source(settings.data, settings.sidecar_dir)
        if settings.data
        else heldout_source(run_dir, settings.sidecar_dir, cfg)
    )
    cache_dir = Path(cfg.cache_dir) if cfg.cache_dir else default_cache_dir(run_dir)
    skipped: list[str] = []
    eps = load_source(source, cfg, task, pc.cameras, cache_dir, stats, skipped)
    keyframes = [episode_keyframes(e, task, source.sidecar_dir, pc.needs.keyframes) for e in eps]
    try:
        ds = TrainingDataset([capped(e, stats.max_keyframes) for e in eps], cfg, task, stats)
    except ValueError as e:  # no frame before any episode's last action
        raise OfflineError(f"{', '.join(map(str, source.paths))}: {e}") from None
    idx = spread_indices(len(ds), settings.samples)
    chunks = predict_chunks(
        policy.model,
        policy.diffusion,
        ds,
        idx,
        cfg.inference_steps,
        settings.seed,
        policy.device,
    )
    episode = ds.index["ep"][idx]
    local = ds.index["cur"][idx, 0] - ds.offsets[0][episode]
    t_ns = np.asarray(
        [eps[e].cameras[0].times_ns[i] for e, i in zip(episode, local, strict=True)], np.int64
    )
    std = np.asarray(stats.action_std, np.float64)
    removed = memory_removed(pc.needs)
    report = build_report(
        chunks, std, episode, keyframes, t_ns, settings.keyframe_window_s, removed
    )
    meta = read_index(run_dir)
    trained = trained_shas(meta)
    rows = episode_rows(chunks, std, episode, len(eps))
    episodes = [
        {
            "path": display(e.path),
            "sha256": e.sha256,
            "trained_on": e.sha256 in trained,
            "keyframes_s": seconds(kf, e.start_ns),
            **row,
        }
        for e, kf, row in zip(eps, keyframes, rows, strict=True)
    ]
    n_trained = sum(r["trained_on"] for r in episodes)
    if n_trained:
        print(
            f"bpp-eval: warning: {n_trained} of {len(eps)} episodes were trained on; their "
            "error is a training error, not a held-out one",
            file=sys.stderr,
        )
    out = settings.out or default_out(run_dir)
    png = out.with_suffix(".png")
    png.parent.mkdir(parents=True, exist_ok=True)
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "run_dir": str(run_dir),
        "task": cfg.task,
        "method": cfg.method,
        "policy_step": int(meta.get("step", -1)),
        "source": source.kind,
        "data": [str(p) for p in settings.data],
        "sidecar_dir": str(source.sidecar_dir) if source.sidecar_dir is not None else None,
        "units": {
            "mae, rmse, change": "the action stream's units (m or rad for the sim tasks)",
            "mae_std, change_std": "action standard deviations of the run's training set",
            "t": "seconds since each episode's start",
        },
        "sampler": {
            "kind": "DDIM, eta 0",
            "steps": cfg.inference_steps,
            "seed": settings.seed,
            "batch": BATCH,
        },
        "latency_s": cfg.delta_s if pc.needs.keyframes else None,
        "samples": int(idx.size),
        "samples_available": len(ds),
        "chunk": pc.chunk,
        "action_dim": pc.action_dim,
        "control_rate_hz": pc.control_rate_hz,
        "obs_rate_hz": pc.obs_rate_hz,
        **report,
        "episodes": episodes,
        "skipped": skipped,
        "trained_on": n_trained,
        "plot": png.name,
        "wall_s": 0.0,
        "host": {"python": platform.python_version(), "torch": torch.__version__},
        "code": code_version(),
    }
    _plot(png, doc, chunks, episode, t_ns, eps, keyframes, std, np.asarray(stats.action_mean))
    doc["wall_s"] = round(time.perf_counter() - t0, 2)
    from trainer.evaluation.evaluate import atomic_write_json

    atomic_write_json(out, doc)
    return doc


def _plot(
    png: Path,
    doc: dict[str, Any],
    chunks: Chunks,
    episode: np.ndarray,
    t_ns: np.ndarray,
    eps: list[EpisodeArrays],
    keyframes: list[np.ndarray | None],
    std: np.ndarray,
    mean: np.ndarray,
) -> None:
    """The figure of the report (`trainer.offline.plot`)."""
    start = np.asarray([e.start_ns for e in eps], np.int64)[episode]
    kf, mp = doc["keyframes"], doc["memory_probe"]
    bars = {"near, full": kf["near"]["mae_std"]}
    blank = f"no {mp['removed']}" if mp["removed"] != "nothing" else ""
    if blank:
        bars[f"near, {blank}"] = mp["blanked_error_near"]["mae_std"]
    bars["elsewhere, full"] = kf["elsewhere"]["mae_std"]
    if blank:
        bars[f"elsewhere, {blank}"] = mp["blanked_error_elsewhere"]["mae_std"]
    bars["all, full"] = doc["chunk_error"]["mae_std"]
    if blank:
        bars[f"all, {blank}"] = mp["blanked_error"]["mae_std"]
    data = PlotData(
        title=f"{doc['run_dir']}: {doc['method']} on {doc['task']}, {doc['samples']} samples "
        f"of {len(eps)} {doc['source']} episodes (step {doc['policy_step']})",
        t_s=(t_ns - start) / 1e9,
        episode=episode,
        err_std=per_sample(chunks.pred - chunks.target, chunks.mask),
        change_std=per_sample(chunks.pred - chunks.blanked, chunks.mask),
        keyframes_s=[seconds(k, e.start_ns) for k, e in zip(keyframes, eps, strict=True)],
        names=[Path(r["path"]).name for r in doc["episodes"]],
        by_step=doc["chunk_error"]["mae_std_by_chunk_step"],
        bars=bars,
        first_pred=chunks.pred[:, 0] * std + mean,
        first_target=chunks.target[:, 0] * std + mean,
        removed=mp["removed"],
    )
    plot_offline(png, data)
