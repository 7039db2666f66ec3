"""A distilled detector's folder, and the detector loaded from it for online use.

Saved detector folder (written atomically, config last): `model.safetensors` and
`detector.json` (`DetectorSpec`: task, cameras, image size, architecture, threshold,
weights sha256, training summary).

`load_detector(folder) -> DistilledDetector`, then
`det.predict(current, previous, jpeg_quality=90) -> Verdict(yes, p_yes, latency_s)` with
camera topic -> `(H, W, 3) uint8` RGB frames (sim `Observation.images`); `det.cameras` lists
the topics it needs, `det.spec.task` the task it was trained for.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from data_schemas.episode import match_cameras
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.records import decode
from trainer.checkpoint import atomic_bytes
from trainer.distill.errors import DistillError
from trainer.distill.model import PairClassifier, prepare_frame
from trainer.model import DEPTHS

FORMAT = "bpp.detector/1"
WEIGHTS = "model.safetensors"
CONFIG = "detector.json"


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
        spec = decode(DetectorSpec, obj, where, "re-run bpp-distill", error=DistillError)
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
        chosen = match_cameras(list(images), self.spec.selectors)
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
