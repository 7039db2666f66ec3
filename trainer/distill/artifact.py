"""A distilled detector's folder, and the detector loaded from it for online use.

Saved detector folder (written atomically, config last): `model.safetensors` and
`detector.json` (`DetectorSpec`: task, cameras, image size, architecture, threshold,
weights sha256, training summary).

`load_detector(folder) -> DistilledDetector`, then
`det.predict(current, previous, jpeg_quality=90) -> Verdict(yes, p_yes, latency_s)` with
camera topic -> `(H, W, 3) uint8` RGB frames (sim `Observation.images`); `det.cameras` lists
the topics it needs, `det.spec.task` the task it was trained for.

Loading checks every field of `detector.json` (one line naming the file, the field and the
fix), reads both files only as regular files (a FIFO in the folder is refused, never waited
on), and bounds the weights file by the size the config's architecture implies before
reading it. `check_task` refuses a detector distilled for another task or prompt.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import os
import re
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from data_schemas.episode import match_cameras
from data_schemas.files import NotRegularFile, read_regular
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.records import decode, encode
from data_schemas.tasks import TASK_NAME
from trainer.core.checkpoint import atomic_bytes
from trainer.distill.errors import DistillError
from trainer.distill.model import PairClassifier, architecture_problem, footprint, prepare_frame
from trainer.policy.model import DEPTHS

FORMAT = "bpp.detector/1"
WEIGHTS = "model.safetensors"
CONFIG = "detector.json"
#: A detector.json larger than this is not one (bpp-distill writes a few KiB).
MAX_CONFIG_BYTES = 1 << 20
#: Bounds of the query rate recorded in detector.json, Hz.
MAX_RATE_HZ = 1000.0
_SHA256 = re.compile(r"[0-9a-f]{64}")
_REDISTILL = "re-run bpp-distill"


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
        return encode(self)

    @staticmethod
    def from_json(obj: Any, where: str) -> DetectorSpec:
        """The spec in parsed `obj`, every field checked. Raises `DistillError` naming
        `where` (the file), the field and the fix."""
        if not isinstance(obj, dict) or obj.get("format") != FORMAT:
            raise DistillError(f"{where}: not a {FORMAT} config; was it written by bpp-distill?")
        spec = decode(DetectorSpec, obj, where, _REDISTILL, error=DistillError)
        problem = spec.problem()
        if problem is not None:
            name, why = problem
            raise DistillError(f"{where}: field {name!r} {why}; {_REDISTILL}")
        return spec

    def problem(self) -> tuple[str, str] | None:
        """The first field whose value cannot work and why (after the type checks of
        `decode`), else None. Sizes are checked before the architecture is counted."""
        if TASK_NAME.fullmatch(self.task) is None:
            return "task", f"is {self.task[:80]!r}, not a task name"
        for name in ("prompt_sha256", "weights_sha256"):
            value = getattr(self, name)
            if _SHA256.fullmatch(value) is None:
                return name, f"is {value[:80]!r}, not a sha256 (64 hex digits)"
        topics = (("cameras", self.cameras), ("selectors", self.selectors))
        for name, names in topics:
            if any(not n for n in names) or len(set(names)) != len(names):
                return name, f"is {list(names)!r}; names must be non-empty and distinct"
        if self.backbone not in DEPTHS:
            return "backbone", f"is {self.backbone!r}; known: {', '.join(DEPTHS)}"
        if not 16 <= self.image_size <= 512:
            return "image_size", f"is {self.image_size}; it must be 16 to 512 px"
        if not (math.isfinite(self.rate_hz) and 0 < self.rate_hz <= MAX_RATE_HZ):
            return "rate_hz", f"is {self.rate_hz}; it must be above 0 and at most {MAX_RATE_HZ:g}"
        if not (math.isfinite(self.threshold) and 0 < self.threshold < 1):
            return (
                "threshold",
                f"is {self.threshold}; it must be a number strictly between 0 and 1 "
                "(bpp-distill writes 0.5)",
            )
        return architecture_problem(len(self.cameras), self.backbone, self.width)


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
        raw = _read(cfg_path, MAX_CONFIG_BYTES)
        if len(raw) > MAX_CONFIG_BYTES:
            raise DistillError(
                f"{cfg_path}: larger than {MAX_CONFIG_BYTES} bytes, not a detector config; "
                f"{_REDISTILL}"
            )
        try:
            obj = json.loads(raw)
        except ValueError as e:
            raise DistillError(f"{cfg_path}: not JSON ({e}); {_REDISTILL}") from None
        self.spec = s = DetectorSpec.from_json(obj, str(cfg_path))
        # The weights file is bounded by what the architecture holds before it is read.
        fp = footprint(len(s.cameras), s.backbone, s.width)
        most = fp.nbytes + 4096 + 512 * fp.tensors  # the values and safetensors' JSON header
        data = _read(w_path, most)
        if not fp.nbytes <= len(data) <= most:
            size = _size(w_path, len(data))
            raise DistillError(
                f"{w_path}: {size} bytes, but {CONFIG} ({s.backbone}, width {s.width}, "
                f"{len(s.cameras)} cameras) implies {fp.nbytes} to {most}; these are not its "
                f"weights. {_REDISTILL.capitalize()}"
            )
        self.weights_sha256 = hashlib.sha256(data).hexdigest()
        if self.weights_sha256 != s.weights_sha256:
            raise DistillError(
                f"{w_path}: sha256 does not match {CONFIG}; the weights were changed after "
                "saving. Re-run bpp-distill"
            )
        self.model = PairClassifier(len(s.cameras), s.backbone, s.width)
        try:
            self.model.load_state_dict(load(data))
        except (SafetensorError, RuntimeError, ValueError) as e:
            raise DistillError(f"{w_path}: weights do not fit {CONFIG} ({e})") from None
        self.threads = threads
        self.device = torch.device(device)
        self.model.to(self.device).eval()
        self.folder = folder

    def check_task(self, name: str, prompt_sha256: str) -> None:
        """Refuse to answer for a task other than the one this detector was distilled for
        (another name, or the same name with another prompt). Raises `DistillError`."""
        s = self.spec
        fix = f"distill one for this task (bpp-distill PATH... --task {name} --out DIR)"
        if s.task != name:
            raise DistillError(f"{self.folder}: distilled for task {s.task}, not {name}; {fix}")
        if s.prompt_sha256 != prompt_sha256:
            raise DistillError(
                f"{self.folder}: distilled for task {name} with another prompt (prompt "
                f"sha256 {s.prompt_sha256[:12]}, this task's {prompt_sha256[:12]}); {fix}"
            )

    def choose(self, topics: Sequence[str]) -> list[str] | None:
        """The topics of `topics` that feed the detector's cameras, in its order: its own
        topic names, else those the task's selectors pick (one per camera); None when
        `topics` cannot feed it."""
        if all(c in topics for c in self.cameras):
            return list(self.cameras)
        chosen = match_cameras(list(topics), self.spec.selectors)
        return chosen if len(chosen) == len(self.cameras) else None

    @property
    def cameras(self) -> tuple[str, ...]:
        return self.spec.cameras

    def pick(self, images: Mapping[str, np.ndarray]) -> list[np.ndarray]:
        """The frames of the detector's cameras from `images` (topic -> frame): exact topic
        names, else the topics the task's selectors pick, in order."""
        chosen = self.choose(list(images))
        if chosen is None:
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


def _read(path: Path, most: int) -> bytes:
    """At most `most + 1` bytes of the regular file `path` (one more than allowed shows it
    is too large). Raises `DistillError`: a FIFO or device is refused at once, never read."""
    try:
        return read_regular(path, limit=most + 1)
    except NotRegularFile as e:
        raise DistillError(
            f"{path}: {e.strerror}; a detector folder holds the files bpp-distill writes. "
            f"Replace it, or {_REDISTILL}"
        ) from None
    except OSError as e:
        raise DistillError(
            f"{path}: cannot read the detector ({e.strerror}); train one with bpp-distill"
        ) from None


def _size(path: Path, fallback: int) -> int:
    """The size of `path`, bytes (`fallback` when it cannot be read)."""
    try:
        return os.stat(path).st_size
    except OSError:
        return fallback
