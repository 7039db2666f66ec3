"""Distilling a task's keyframe detector into a small image classifier (and running it).

- `data`: every labeled query of a task's sidecars as a (previous, current) frame sample;
  train/held-out split by episode.
- `model`: `PairClassifier`, a ResNet trunk per camera and an MLP head giving P(YES).
- `train`: the balanced, review-weighted training loop and `distill` (episodes in, a saved
  detector out).
- `evaluate`: held-out episodes scored like `bpp-label score`.
- `artifact`: the detector folder (`detector.json`, `model.safetensors`) and
  `DistilledDetector`, the loaded detector for online use.
- `backend`: the `detector` VLM backend of `bpp-label` (registered through the
  `bpp.vlm_backends` entry point, so the labeler never imports the trainer).

Public API for online use (bpp-eval): `load_detector(folder) -> DistilledDetector`, then
`det.predict(current, previous, jpeg_quality=90) -> Verdict(yes, p_yes, latency_s)`.
"""

from trainer.distill.artifact import DistilledDetector, Verdict, load_detector

__all__ = ["DistilledDetector", "Verdict", "load_detector"]
