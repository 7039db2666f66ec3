"""Distilling a task's keyframe detector into a small image classifier (and running it).

Data: every labeled query of a task's sidecars is one sample: the frames of the selected
cameras at the query time ("current") and at the previous query ("previous"; the current
frame again at the first query, or when the task shows no previous frame), labeled with the
sidecar's answer (`unknown` skipped). Human-reviewed episodes weigh `reviewed_weight` times
more. Episodes are split into train and held-out sets by a seeded hash of their sha256, so
no episode is on both sides.

Model (`PairClassifier`): one ResNet trunk per camera (the policy's encoder family,
`trainer.model.ResNet`), shared by the previous and current frames; each frame's feature map
is pooled to 2x2 and the head sees [current, current - previous] of every camera, then an
MLP gives one logit of P(YES). Loss: binary cross-entropy on batches drawn with YES and NO
queries equally likely (keyframe signals are rare) and, within a class, reviewed episodes
`reviewed_weight` times as likely.

Saved detector folder (written atomically, config last): `model.safetensors` and
`detector.json` (`DetectorSpec`: task, cameras, image size, architecture, threshold,
weights sha256, training summary).

Public API for online use (bpp-eval): `load_detector(folder) -> DistilledDetector`, then
`det.predict(current, previous, jpeg_quality=90) -> Verdict(yes, p_yes, latency_s)` with
camera topic -> `(H, W, 3) uint8` RGB frames (sim `Observation.images`); `det.cameras` lists
the topics it needs, `det.spec.task` the task it was trained for.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn

from data_schemas import sidecar as sc
from data_schemas.errors import BppError
from data_schemas.hashing import episode_sha256
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.readers import open_episode
from data_schemas.tasks import Task
from trainer.checkpoint import atomic_bytes
from trainer.frame_cache import resize_rgb
from trainer.model import DEPTHS, ResNet

FORMAT = "bpp.detector/1"
WEIGHTS = "model.safetensors"
CONFIG = "detector.json"
POOL = 2


class DistillError(BppError):
    """The detector cannot be trained or loaded (no labels, bad folder, camera mismatch)."""


# ----------------------------------------------------------------------------- model


class PairClassifier(nn.Module):
    """(previous, current) frames per camera -> logit of YES.

    Inputs: `prev`, `cur`: (B, C, S, S, 3) uint8 for C cameras. Output: (B,) float logits.
    """

    def __init__(self, n_cams: int, backbone: str = "resnet10", width: int = 16) -> None:
        super().__init__()
        self.encoders = nn.ModuleList(ResNet(backbone, width) for _ in range(n_cams))
        self.pool = nn.AdaptiveAvgPool2d(POOL)
        feat = 8 * width * POOL * POOL
        self.head = nn.Sequential(
            nn.Linear(2 * feat * n_cams, 64), nn.ReLU(), nn.Dropout(0.1), nn.Linear(64, 1)
        )

    def forward(self, prev: Tensor, cur: Tensor) -> Tensor:
        B = cur.shape[0]
        parts = []
        for c, enc in enumerate(self.encoders):
            x = torch.cat([prev[:, c], cur[:, c]], 0).permute(0, 3, 1, 2).float()
            f = self.pool(enc(x.div(127.5).sub(1.0))).flatten(1)  # (2B, feat)
            fp, fc = f[:B], f[B:]
            parts += [fc, fc - fp]
        return self.head(torch.cat(parts, 1)).squeeze(1)


# ----------------------------------------------------------------------------- spec


@dataclass(frozen=True)
class DetectorSpec:
    """`detector.json`: everything needed to rebuild and run a distilled detector."""

    task: str
    prompt_sha256: str
    #: Camera topics, one encoder each, in order.
    cameras: tuple[str, ...]
    #: The task's camera selectors (used when a source names its topics differently).
    selectors: tuple[str, ...]
    use_previous: bool
    image_size: int
    backbone: str
    width: int
    rate_hz: float
    threshold: float = 0.5
    weights_sha256: str = ""
    training: dict[str, Any] = field(default_factory=dict)
    format: str = FORMAT

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["cameras"], d["selectors"] = list(self.cameras), list(self.selectors)
        return d

    @staticmethod
    def from_json(obj: Any, where: str) -> DetectorSpec:
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise DistillError(f"{where}: not a {FORMAT} config; was it written by bpp-distill?")
        try:
            spec = DetectorSpec(
                task=str(obj["task"]),
                prompt_sha256=str(obj["prompt_sha256"]),
                cameras=tuple(str(c) for c in obj["cameras"]),
                selectors=tuple(str(c) for c in obj["selectors"]),
                use_previous=bool(obj["use_previous"]),
                image_size=int(obj["image_size"]),
                backbone=str(obj["backbone"]),
                width=int(obj["width"]),
                rate_hz=float(obj["rate_hz"]),
                threshold=float(obj["threshold"]),
                weights_sha256=str(obj["weights_sha256"]),
                training=dict(obj.get("training", {})),
            )
        except (KeyError, TypeError, ValueError) as e:
            raise DistillError(
                f"{where}: malformed detector config ({e}); re-run bpp-distill"
            ) from None
        if spec.backbone not in DEPTHS or not spec.cameras or not 16 <= spec.image_size <= 512:
            raise DistillError(f"{where}: unsupported detector config; re-run bpp-distill")
        return spec


def save_detector(folder: Path, spec: DetectorSpec, model: PairClassifier) -> DetectorSpec:
    """Write weights then config (atomic each; the config names the weights' sha256)."""
    from safetensors.torch import save

    folder.mkdir(parents=True, exist_ok=True)
    data = save({k: v.detach().contiguous().cpu() for k, v in model.state_dict().items()})
    atomic_bytes(folder / WEIGHTS, data)
    spec = dataclasses.replace(spec, weights_sha256=hashlib.sha256(data).hexdigest())
    atomic_bytes(folder / CONFIG, (json.dumps(spec.to_json(), indent=1) + "\n").encode())
    return spec


def prepare_frame(rgb: np.ndarray, size: int) -> np.ndarray:
    """(H, W, 3) uint8 -> (size, size, 3) uint8, as training saw its frames."""
    return resize_rgb(np.ascontiguousarray(rgb[..., :3]), size)


@dataclass(frozen=True)
class Verdict:
    """One online answer: YES?, P(YES) and the wall time the forward pass took, s."""

    yes: bool
    p_yes: float
    latency_s: float


class DistilledDetector:
    """A trained detector folder, ready for queries (CPU by default).

    `threads`: torch CPU threads for its forward passes; one is fastest for this small
    model at batch size one and keeps a busy machine from stalling on thread handoffs.
    The setting is applied around each call and restored after, so a policy in the same
    process keeps its own. None uses torch's setting.
    """

    def __init__(self, folder: Path, device: str = "cpu", threads: int | None = 1) -> None:
        from safetensors import SafetensorError
        from safetensors.torch import load

        cfg_path, w_path = folder / CONFIG, folder / WEIGHTS
        try:
            obj = json.loads(cfg_path.read_text())
            data = w_path.read_bytes()
        except OSError as e:
            raise DistillError(
                f"{folder}: cannot read the detector ({e.strerror}); train one with bpp-distill"
            ) from None
        except ValueError as e:
            raise DistillError(f"{cfg_path}: not JSON ({e}); re-run bpp-distill") from None
        self.spec = DetectorSpec.from_json(obj, str(cfg_path))
        self.weights_sha256 = hashlib.sha256(data).hexdigest()
        if self.weights_sha256 != self.spec.weights_sha256:
            raise DistillError(
                f"{w_path}: sha256 does not match {CONFIG}; the weights were changed after "
                "saving. Re-run bpp-distill"
            )
        s = self.spec
        self.model = PairClassifier(len(s.cameras), s.backbone, s.width)
        try:
            self.model.load_state_dict(load(data))
        except (SafetensorError, RuntimeError, ValueError) as e:
            raise DistillError(f"{w_path}: weights do not fit {CONFIG} ({e})") from None
        self.threads = threads
        self.device = torch.device(device)
        self.model.to(self.device).eval()
        self.folder = folder

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.spec.cameras

    def pick(self, images: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """The frames of the detector's cameras from `images` (topic -> frame): exact topic
        names, else the topics the task's selectors pick, in order."""
        if all(c in images for c in self.cameras):
            return [images[c] for c in self.cameras]
        chosen = [t for t in images if any(s in t for s in self.spec.selectors)]
        if len(chosen) != len(self.cameras):
            raise DistillError(
                f"{self.folder}: needs cameras {list(self.cameras)}, got {sorted(images)}; "
                "pass those cameras or distill a detector for these"
            )
        return [images[t] for t in chosen]

    @torch.no_grad()
    def probabilities(self, prev: np.ndarray, cur: np.ndarray) -> np.ndarray:
        """P(YES) for a batch: `prev`, `cur` (B, C, S, S, 3) uint8 -> (B,) float."""
        p = torch.from_numpy(np.ascontiguousarray(prev)).to(self.device)
        c = torch.from_numpy(np.ascontiguousarray(cur)).to(self.device)
        before = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            return torch.sigmoid(self.model(p, c)).cpu().numpy().astype(np.float64)
        finally:
            torch.set_num_threads(before)

    def predict(
        self,
        current: Mapping[str, np.ndarray],
        previous: Mapping[str, np.ndarray] | None = None,
        jpeg_quality: int | None = None,
    ) -> Verdict:
        """Answer one query. `current`/`previous`: camera topic -> (H, W, 3) uint8 RGB;
        `previous` None (first query, or a task without a previous frame) uses `current`.

        `jpeg_quality`: pass rendered frames through JPEG first, as recorded training
        frames were (sim.record writes quality 90); None uses the pixels as given.
        """
        t0 = time.perf_counter()
        size = self.spec.image_size

        def prep(f: np.ndarray) -> np.ndarray:
            if jpeg_quality is not None:
                f = ImageFrame(0, "jpeg", encode_jpeg(f, jpeg_quality)).rgb()
            return prepare_frame(f, size)

        cur = np.stack([prep(f) for f in self.pick(current)])
        if previous is None or not self.spec.use_previous:
            prev = cur
        else:
            prev = np.stack([prep(f) for f in self.pick(previous)])
        p = float(self.probabilities(prev[None], cur[None])[0])
        return Verdict(p >= self.spec.threshold, p, time.perf_counter() - t0)


def load_detector(folder: Path, device: str = "cpu", threads: int | None = 1) -> DistilledDetector:
    """The detector saved in `folder` by bpp-distill. Raises `DistillError`."""
    return DistilledDetector(Path(folder), device, threads)


# ----------------------------------------------------------------------------- data


@dataclass(frozen=True)
class EpisodeSamples:
    """Every query of one episode as classifier input.

    `prev`, `cur`: (Q, C, S, S, 3) uint8; `labels`: (Q,) float32 in {0, 1} (the sidecar's
    answer); `known`: (Q,) bool, False where the answer is unknown (not trained on);
    `times_ns`: (Q,) query times, ns.
    """

    path: Path
    sha256: str
    reviewed: bool
    prev: np.ndarray
    cur: np.ndarray
    labels: np.ndarray
    known: np.ndarray
    times_ns: tuple[int, ...]
    sidecar: sc.Sidecar


def episode_samples(
    path: Path, side: sc.Sidecar, task: Task, image_size: int, cameras: Sequence[str]
) -> EpisodeSamples:
    """Decode the frames of every query of `side` at `image_size` (each frame once)."""
    times = [q.t_ns for q in side.queries]
    if not times:
        raise DistillError(f"{path}: its {task.name} sidecar has no queries; relabel it")
    with open_episode(path) as ep:
        missing = [c for c in cameras if c not in ep.topics]
        if missing:
            raise DistillError(f"{path}: has no camera {missing[0]}; distill per camera set")
        cur = np.zeros((len(times), len(cameras), image_size, image_size, 3), np.uint8)
        for ci, c in enumerate(cameras):
            frame_t = [ep.frame_time_at(c, t) for t in times]
            got = ep.frames(c, sorted({t for t in frame_t if t is not None}))
            small = {t: prepare_frame(f.rgb(), image_size) for t, f in got.items()}
            for k, ft in enumerate(frame_t):
                if ft is not None:  # black before a camera's first frame
                    cur[k, ci] = small[ft]
    prev = cur.copy()
    if task.use_previous:
        prev[1:] = cur[:-1]
    return EpisodeSamples(
        path=path,
        sha256=side.episode.sha256,
        reviewed=side.human_reviewed,
        prev=prev,
        cur=cur,
        labels=np.array([q.answer == "yes" for q in side.queries], np.float32),
        known=np.array([q.answer != "unknown" for q in side.queries], bool),
        times_ns=tuple(times),
        sidecar=side,
    )


def labeled_episodes(
    items: Sequence[tuple[Path, Path]], task: Task, labels_dir: Path | None = None
) -> tuple[list[tuple[Path, sc.Sidecar]], list[str]]:
    """(episode, sidecar) for every episode with a current sidecar of `task`, and one-line
    reasons for those skipped (no sidecar, stale, other prompt)."""
    out, skipped = [], []
    for ep, root in items:
        p = sc.sidecar_path(ep, task.name, labels_dir, root)
        try:
            side = sc.load(p)
        except BppError as e:
            skipped.append(f"{e}" if p.exists() else f"{ep}: no {task.name} sidecar; label it")
            continue
        if side.episode.sha256 != episode_sha256(ep):
            skipped.append(f"{p}: the episode changed since labeling; relabel it")
            continue
        out.append((ep, side))
    return out, skipped


def split_episodes(shas: Sequence[str], val_fraction: float, seed: int) -> list[bool]:
    """Held-out flags per episode: a seeded hash order, at least one episode on each side
    when there are two or more."""
    n = len(shas)
    if n < 2 or val_fraction <= 0:
        return [False] * n
    n_val = min(n - 1, max(1, round(val_fraction * n)))
    order = sorted(range(n), key=lambda i: hashlib.sha256(f"{seed}:{shas[i]}".encode()).digest())
    val = set(order[:n_val])
    return [i in val for i in range(n)]


# ----------------------------------------------------------------------------- training


@dataclass(frozen=True)
class DistillConfig:
    """`bpp-distill` settings."""

    steps: int = 400
    image_size: int = 64
    batch_size: int = 32
    lr: float = 2e-3
    backbone: str = "resnet10"
    width: int = 16
    reviewed_weight: float = 3.0
    val_fraction: float = 0.25
    seed: int = 0
    #: Random shift of both frames together, px (augmentation).
    shift_px: int = 3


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


@torch.no_grad()
def predict_samples(model: PairClassifier, e: EpisodeSamples, batch: int = 64) -> np.ndarray:
    """P(YES) per query of `e`, (Q,) float."""
    out = []
    for lo in range(0, len(e.labels), batch):
        p = torch.from_numpy(e.prev[lo : lo + batch])
        c = torch.from_numpy(e.cur[lo : lo + batch])
        out.append(torch.sigmoid(model(p, c)).numpy())
    return np.concatenate(out) if out else np.zeros(0)


# ----------------------------------------------------------------------------- end to end


@dataclass(frozen=True)
class HeldOut:
    """Scores of one held-out episode: against `reference` ("ground-truth", "reviewed" or
    "teacher", the sidecar's own answers) and per-query accuracy against the teacher."""

    path: Path
    reference: str
    counts: Any  # labeler.scoring.Counts
    teacher_accuracy: float | None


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


def _reference(e: EpisodeSamples, task: Task) -> tuple[str, Any]:
    """The best reference an episode has: reviewed keyframes, else sim ground truth, else
    its own (teacher) answers."""
    from labeler import scoring
    from labeler.schedule import effective_answers
    from labeler.score_cli import ground_truth_reference

    side = e.sidecar
    if side.human_reviewed:
        return "reviewed", scoring.Reference(tuple(k.t_ns for k in side.keyframes))
    if task.signal:
        try:
            return "ground-truth", ground_truth_reference(e.path, task)
        except BppError:
            pass
    phi = tuple(effective_answers([q.answer for q in side.queries]))
    return "teacher", scoring.Reference(tuple(k.t_ns for k in side.keyframes), e.times_ns, phi)


def evaluate_episode(
    model: PairClassifier, e: EpisodeSamples, task: Task, threshold: float, tau_s: float
) -> HeldOut:
    """Detector answers on every query of `e`, scored like `bpp-label score`."""
    from labeler import scoring

    p = predict_samples(model, e)
    answers: list[sc.Answer] = ["yes" if v >= threshold else "no" for v in p]
    det = scoring.detection_from_answers(e.times_ns, answers, task.max_keyframes)
    kind, ref = _reference(e, task)
    known = e.known
    acc = float(((p >= threshold) == (e.labels > 0))[known].mean()) if known.any() else None
    return HeldOut(e.path, kind, scoring.episode_counts(det, ref, tau_s), acc)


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
    save it to `out`. Raises `DistillError` when there is nothing to train on."""
    pairs, skipped = labeled_episodes(items, task, labels_dir)
    if not pairs:
        raise DistillError(
            f"no episode has a {task.name} sidecar; label them first (bpp-label ... --task "
            f"{task.name})"
        )
    cameras = tuple(pairs[0][1].detector.cameras)
    samples: list[EpisodeSamples] = []
    for ep, side in pairs:
        if tuple(side.detector.cameras) != cameras:
            skipped.append(
                f"{ep}: labeled with cameras {list(side.detector.cameras)}, not "
                f"{list(cameras)}; relabel with the same --camera"
            )
            continue
        samples.append(episode_samples(ep, side, task, cfg.image_size, cameras))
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
    every = max(1, cfg.steps // 10)
    window: list[float] = []

    def on_step(step: int, loss: float) -> None:
        window.append(loss)
        if (step + 1) % every == 0 or step + 1 == cfg.steps:
            log(f"step {step + 1}/{cfg.steps}  loss {np.mean(window):.4f}")
            window.clear()

    model = train_classifier(train, len(cameras), cfg, on_step)
    train_s = time.perf_counter() - t0
    threshold = 0.5
    results = tuple(evaluate_episode(model, e, task, threshold, tau_s) for e in val)
    # CPU latency of one query as the backend runs it (batch of one), median of a few.
    probe = (val or train)[0]
    lat = []
    for k in range(min(20, len(probe.labels))):
        t1 = time.perf_counter()
        with torch.no_grad():
            model(torch.from_numpy(probe.prev[k : k + 1]), torch.from_numpy(probe.cur[k : k + 1]))
        lat.append(time.perf_counter() - t1)
    ms = 1000.0 * float(np.median(lat)) if lat else 0.0
    from labeler import scoring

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
        rate_hz=pairs[0][1].detector.rate_hz,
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
            "teacher": {
                "backend": pairs[0][1].detector.backend,
                "model": pairs[0][1].detector.model,
            },
        },
    )
    spec = save_detector(out, spec, model)
    return DistillResult(spec, out, len(train), len(val), n_train, results, tuple(skipped), ms)
