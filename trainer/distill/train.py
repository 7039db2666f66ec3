"""Training a distilled detector, and `distill`: labeled episodes in, a saved detector out.

Loss: binary cross-entropy on batches drawn with YES and NO queries equally likely (keyframe
signals are rare) and, within a class, human-reviewed episodes `reviewed_weight` times as
likely.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from data_schemas import sidecar as sc
from data_schemas.tasks import Task
from labeler import scoring
from trainer.core.distill_config import DistillConfig
from trainer.distill.artifact import DetectorSpec, save_detector
from trainer.distill.data import EpisodeSamples, episode_samples, labeled_episodes, split_episodes
from trainer.distill.errors import DistillError
from trainer.distill.evaluate import HeldOut, evaluate_episode
from trainer.distill.model import PairClassifier, architecture_problem


def _augment(prev: Tensor, cur: Tensor, shift: int, gen: torch.Generator) -> tuple[Tensor, Tensor]:
    """Same random translation and brightness for both frames of a sample."""
    if shift > 0:
        dy, dx = (int(v) for v in torch.randint(-shift, shift + 1, (2,), generator=gen))
        prev = torch.roll(prev, (dy, dx), dims=(2, 3))
        cur = torch.roll(cur, (dy, dx), dims=(2, 3))
    gain = float(0.85 + 0.3 * torch.rand((), generator=gen))
    return (prev.float() * gain).clamp(0, 255).to(torch.uint8), (cur.float() * gain).clamp(
        0, 255
    ).to(torch.uint8)


def draw_probabilities(labels: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """How likely each sample is drawn into a batch: (N,) labels in {0, 1} and (N,) weights
    -> (N,) probabilities summing to 1.

    YES and NO are drawn equally often (keyframe signals are rare, so every batch sees
    positives and the loss needs no class weight); within a class, proportionally to the
    weight (reviewed episodes count more). With one class only, by weight alone.
    """
    y, w = labels > 0, weights.astype(np.float64)
    if y.any() and (~y).any():
        p = w * np.where(y, 0.5 / w[y].sum(), 0.5 / w[~y].sum())
    else:
        p = w / w.sum()
    return p / p.sum()


def train_classifier(
    train: Sequence[EpisodeSamples],
    n_cams: int,
    cfg: DistillConfig,
    log: Callable[[int, float], None] | None = None,
) -> PairClassifier:
    """Fit a `PairClassifier` on the samples of `train` for `cfg.steps` steps."""
    prev = np.concatenate([e.prev[e.known] for e in train])
    cur = np.concatenate([e.cur[e.known] for e in train])
    y = np.concatenate([e.labels[e.known] for e in train])
    w = np.concatenate(
        [np.full(int(e.known.sum()), cfg.reviewed_weight if e.reviewed else 1.0) for e in train]
    ).astype(np.float32)
    if len(y) == 0:
        raise DistillError("no labeled query in the training episodes; label them first")
    torch.manual_seed(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed)
    model = PairClassifier(n_cams, cfg.backbone, cfg.width)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=1e-4)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, cfg.lr, total_steps=max(1, cfg.steps))
    prev_t, cur_t = torch.from_numpy(prev), torch.from_numpy(cur)
    y_t = torch.from_numpy(y)
    p_t = torch.from_numpy(draw_probabilities(y, w))
    model.train()
    for step in range(cfg.steps):
        idx = torch.multinomial(p_t, cfg.batch_size, replacement=True, generator=gen)
        bp, bc = _augment(prev_t[idx], cur_t[idx], cfg.shift_px, gen)
        logits = model(bp, bc)
        loss = nn.functional.binary_cross_entropy_with_logits(logits, y_t[idx])
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if log is not None:
            log(step, loss.item())
    model.eval()
    return model


@dataclass(frozen=True)
class DistillResult:
    spec: DetectorSpec
    folder: Path
    train_episodes: int
    val_episodes: int
    train_queries: int
    val: tuple[HeldOut, ...]
    skipped: tuple[str, ...]
    ms_per_query: float


def _samples(
    pairs: Sequence[tuple[Path, sc.Sidecar]], task: Task, image_size: int, skipped: list[str]
) -> tuple[tuple[str, ...], list[EpisodeSamples]]:
    """The cameras of the first sidecar and the samples of every episode labeled with the
    same cameras (the others are appended to `skipped` with the fix)."""
    cameras = tuple(pairs[0][1].detector.cameras)
    samples: list[EpisodeSamples] = []
    for ep, side in pairs:
        if tuple(side.detector.cameras) != cameras:
            skipped.append(
                f"{ep}: labeled with cameras {list(side.detector.cameras)}, not "
                f"{list(cameras)}; relabel with the same --camera"
            )
            continue
        samples.append(episode_samples(ep, side, task, image_size, cameras))
    return cameras, samples


def _loss_logger(steps: int, log: Callable[[str], None]) -> Callable[[int, float], None]:
    """A `train_classifier` callback logging the mean loss ten times over `steps`."""
    every = max(1, steps // 10)
    window: list[float] = []

    def on_step(step: int, loss: float) -> None:
        window.append(loss)
        if (step + 1) % every == 0 or step + 1 == steps:
            log(f"step {step + 1}/{steps}  loss {np.mean(window):.4f}")
            window.clear()

    return on_step


@torch.no_grad()
def _ms_per_query(model: PairClassifier, probe: EpisodeSamples) -> float:
    """CPU latency of one query as the backend runs it (batch of one), median of a few, ms."""
    lat = []
    for k in range(min(20, len(probe.labels))):
        t1 = time.perf_counter()
        model(torch.from_numpy(probe.prev[k : k + 1]), torch.from_numpy(probe.cur[k : k + 1]))
        lat.append(time.perf_counter() - t1)
    return 1000.0 * float(np.median(lat)) if lat else 0.0


def _check_architecture(n_cams: int, cfg: DistillConfig) -> None:
    """Refuse a detector that `load_detector` would refuse (`model.architecture_problem`)."""
    problem = architecture_problem(n_cams, cfg.backbone, cfg.width)
    if problem is not None:
        name, why = problem
        if name == "width":
            raise DistillError(f"--width {why}; use a smaller --width")
        raise DistillError(f"the labels' cameras: {why}; label fewer cameras (bpp-label --camera)")


def distill(
    items: Sequence[tuple[Path, Path]],
    task: Task,
    out: Path,
    cfg: DistillConfig,
    labels_dir: Path | None = None,
    tau_s: float = 1.0,
    log: Callable[[str], None] = print,
) -> DistillResult:
    """Train a detector for `task` on the labeled episodes in `items` = (episode, root) and
    save it to `out`. Raises `DistillError` when there is nothing to train on, or for an
    architecture larger than a detector may be (checked before anything is read)."""
    _check_architecture(1, cfg)
    pairs, skipped = labeled_episodes(items, task, labels_dir)
    if not pairs:
        raise DistillError(
            f"no episode has a {task.name} sidecar; label them first (bpp-label ... --task "
            f"{task.name})"
        )
    cameras, samples = _samples(pairs, task, cfg.image_size, skipped)
    _check_architecture(len(cameras), cfg)
    held = split_episodes([e.sha256 for e in samples], cfg.val_fraction, cfg.seed)
    train = [e for e, h in zip(samples, held, strict=True) if not h]
    val = [e for e, h in zip(samples, held, strict=True) if h]
    n_train = sum(int(e.known.sum()) for e in train)
    n_yes = sum(float(e.labels[e.known].sum()) for e in train)
    log(
        f"{task.name}: {len(train)} train / {len(val)} held-out episodes, {n_train} train "
        f"queries ({n_yes:.0f} YES), cameras {', '.join(cameras)}, {cfg.image_size} px"
    )
    t0 = time.perf_counter()
    model = train_classifier(train, len(cameras), cfg, _loss_logger(cfg.steps, log))
    train_s = time.perf_counter() - t0
    threshold = 0.5
    results = tuple(evaluate_episode(model, e, task, threshold, tau_s) for e in val)
    ms = _ms_per_query(model, (val or train)[0])
    teacher = pairs[0][1].detector
    overall = scoring.overall([r.counts for r in results]).to_json() if results else None
    spec = DetectorSpec(
        task=task.name,
        prompt_sha256=task.prompt_sha256,
        cameras=cameras,
        selectors=tuple(task.cameras),
        use_previous=task.use_previous,
        image_size=cfg.image_size,
        backbone=cfg.backbone,
        width=cfg.width,
        rate_hz=teacher.rate_hz,
        threshold=threshold,
        training={
            "steps": cfg.steps,
            "train_episodes": [e.path.name for e in train],
            "held_out_episodes": [e.path.name for e in val],
            "train_queries": n_train,
            "train_yes": int(n_yes),
            "reviewed_weight": cfg.reviewed_weight,
            "seed": cfg.seed,
            "train_s": round(train_s, 1),
            "ms_per_query": round(ms, 2),
            "held_out_score": overall,
            "teacher": {"backend": teacher.backend, "model": teacher.model},
        },
    )
    spec = save_detector(out, spec, model)
    return DistillResult(spec, out, len(train), len(val), n_train, results, tuple(skipped), ms)
