"""The `distilled` backend (formerly `detector`, still accepted): a distilled local
classifier (bpp-distill) answering queries.

`--vlm distilled --model detectors/T` loads the detector folder; each request's JPEGs are
decoded, resized to the detector's input and classified on the CPU in milliseconds. Replies
are "YES"/"NO" like a VLM's, so the engine, cache and sidecars treat it as any backend. The
weights' sha256 is part of `params()`, so a retrained detector never reuses cached answers.
Registered as `detector` in the `bpp.vlm_backends` entry-point group (pyproject.toml), so
the labeler lists and builds it without importing the trainer. Listing backends does not
load it; choosing it does (and with it torch).

A detector distilled for another task (name or prompt) than the one being labeled or
evaluated is refused when the backend is built; an episode without the cameras the detector
needs is refused in `prepare` (one line naming both sets: asking again cannot help).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np

from data_schemas.errors import BppError, EpisodeError
from labeler.vlm.base import BackendConfig, Capabilities, RequestRejected, VlmReply, VlmRequest
from trainer.distill.artifact import load_detector

if TYPE_CHECKING:
    from data_schemas.episode import Episode


def _decode(jpeg: bytes) -> np.ndarray:
    """JPEG/PNG bytes -> (H, W, 3) uint8 RGB. Raises RequestRejected for undecodable bytes."""
    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR) if jpeg else None
    if bgr is None:
        raise RequestRejected("an image of the request does not decode")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


class DetectorBackend:
    name = "distilled"
    cacheable = True
    #: Classifies on this CPU in milliseconds; no batch API, bills nothing.
    capabilities = Capabilities(location="local")

    def __init__(self, cfg: BackendConfig) -> None:
        if not cfg.model:
            raise BppError("--vlm distilled needs --model DIR, a folder written by bpp-distill")
        self.detector = load_detector(Path(cfg.model))
        if cfg.task_name is not None:
            self.detector.check_task(cfg.task_name, cfg.task_prompt_sha256 or "")
        self.model = str(cfg.model)

    def params(self) -> dict[str, str]:
        s = self.detector.spec
        return {
            "weights_sha256": self.detector.weights_sha256,
            "threshold": f"{s.threshold:g}",
            "image_size": str(s.image_size),
        }

    def prepare(self, episode: Episode, episode_key: str) -> None:
        """Refuse an episode that cannot feed the detector's cameras (every query of it
        would be rejected, and labeling it again would not change that)."""
        det = self.detector
        every = episode.all_image_topics()
        if all(c in every for c in det.cameras) or det.choose(episode.image_topics()) is not None:
            return
        raise EpisodeError(
            f"{episode.path}: the detector {det.folder} needs cameras {list(det.cameras)} "
            f"(or {len(det.cameras)} matching {list(det.spec.selectors)}); the episode has "
            f"{every or 'none'}. Distill a detector for these cameras or use another --vlm"
        )

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        current = {p.camera: _decode(p.jpeg) for p in request.images if p.role == "current"}
        previous = {p.camera: _decode(p.jpeg) for p in request.images if p.role == "previous"}
        try:
            verdict = self.detector.predict(current, previous or None)
        except BppError as e:
            raise RequestRejected(str(e)) from None
        return VlmReply("YES" if verdict.yes else "NO")

    async def aclose(self) -> None:
        pass
