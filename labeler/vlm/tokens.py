"""Input tokens one image costs, by each provider's documented rule: the `image_tokens` of a
backend's `Capabilities` (a backend without one bills nothing).

- Gemini 3 (`gemini-3*`): a fixed count per image by `media_resolution`: low 280, medium
  560, high 1120; unset is high.
- Gemini 2.x: 258 per 768 x 768 tile (one tile for images up to 384 px on both sides);
  `media_resolution` low 64, medium or high 256 per image.
- OpenAI-compatible (`detail`): low 85; otherwise 85 + 170 per 512 px tile after scaling
  into 2048 x 2048 and the short side to 768 px. Local servers count their own way: treat
  it as an estimate.

Pure functions of (model, media_resolution, (W, H) px), so the registry can declare them
without importing a backend or the pricing that uses them.
"""

from __future__ import annotations

import math


def gemini_image_tokens(model: str, media_resolution: str | None, size: tuple[int, int]) -> int:
    """Tokens of one `size` (W, H px) image sent to Gemini `model`."""
    w, h = size
    if model.startswith("gemini-3"):
        return {"low": 280, "medium": 560}.get(media_resolution or "high", 1120)
    if media_resolution == "low":
        return 64
    if media_resolution in ("medium", "high"):
        return 256
    if w <= 384 and h <= 384:
        return 258
    return 258 * math.ceil(w / 768) * math.ceil(h / 768)


def openai_image_tokens(model: str, media_resolution: str | None, size: tuple[int, int]) -> int:
    """Tokens of one `size` (W, H px) image at OpenAI `detail` (`media_resolution`); the
    rule is the same for every model."""
    if media_resolution == "low":
        return 85
    w, h = size
    fit = min(1.0, 2048 / max(w, h))
    fw, fh = w * fit, h * fit
    short = min(1.0, 768 / min(fw, fh))
    return 85 + 170 * math.ceil(fw * short / 512) * math.ceil(fh * short / 512)
