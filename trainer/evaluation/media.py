"""Rollout media: MP4 videos (cameras side by side) and filmstrips with keyframes marked.

Like the paper's appendix figures: a row of frames through the episode, the detected
keyframes among them drawn with a coloured border and labelled with their query time and
the time the policy first saw them.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from trainer.evaluation.rollout import EpisodeResult

#: Border colour of keyframe tiles, RGB.
KEYFRAME_RGB = (230, 40, 40)
FPS = 15


def side_by_side(images: dict[str, np.ndarray], cameras: Sequence[str]) -> np.ndarray:
    """`(H, sum W, 3) uint8`: the cameras' frames left to right (top before wrist).

    Frames of other heights are resized to the first one's height."""
    order = sorted(cameras, key=lambda c: ("wrist" in c, c))
    tiles = [images[c] for c in order if c in images]
    h = tiles[0].shape[0]
    tiles = [
        t if t.shape[0] == h else cv2.resize(t, (round(t.shape[1] * h / t.shape[0]), h))
        for t in tiles
    ]
    return np.concatenate(tiles, axis=1)


def write_video(path: Path, frames: Sequence[np.ndarray], fps: float = FPS) -> Path:
    """MP4 (OpenCV 'mp4v') of RGB `frames`, each `(H, W, 3) uint8` of one size."""
    path.parent.mkdir(parents=True, exist_ok=True)
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"mp4v"), fps, (w, h))
    if not vw.isOpened():
        raise OSError(f"{path}: OpenCV cannot open an mp4v writer")
    try:
        for f in frames:
            vw.write(np.ascontiguousarray(f[..., ::-1]))
    finally:
        vw.release()
    return path


def _label(tile: np.ndarray, text: str, color: tuple[int, int, int]) -> np.ndarray:
    """`tile` with a caption strip of `text` below it."""
    w = tile.shape[1]
    scale = max(0.3, w / 400)
    strip = np.full((max(14, round(22 * scale)), w, 3), 255, np.uint8)
    cv2.putText(
        strip,
        text,
        (3, strip.shape[0] - 5),
        cv2.FONT_HERSHEY_SIMPLEX,
        scale,
        color,
        1,
        cv2.LINE_AA,
    )
    return np.concatenate([tile, strip], axis=0)


def filmstrip(
    frames: Sequence[tuple[int, np.ndarray]],
    keyframes: Sequence[tuple[int, int]],
    n_tiles: int = 8,
    border: int = 4,
) -> np.ndarray:
    """`(H', W', 3) uint8` strip of evenly spaced frames plus every keyframe, in time order.

    `frames`: (t_ns, composite image) at the camera rate; `keyframes`: (query t_ns,
    detected t_ns). Keyframe tiles get a `KEYFRAME_RGB` border and a "KF" label.
    """
    times = np.asarray([t for t, _ in frames], np.int64)
    picks = {int(i): None for i in np.linspace(0, len(frames) - 1, n_tiles).round()}
    kf_at: dict[int, tuple[int, int]] = {}
    for q, d in keyframes:
        i = max(0, int(np.searchsorted(times, q, side="right")) - 1)
        kf_at[i] = (q, d)
        picks[i] = None
    tiles = []
    for i in sorted(picks):
        t, img = frames[i]
        tile = img.copy()
        if i in kf_at:
            q, d = kf_at[i]
            tile = cv2.copyMakeBorder(
                tile, border, border, border, border, cv2.BORDER_CONSTANT, value=KEYFRAME_RGB
            )
            tile = _label(tile, f"KF {q / 1e9:.1f}s (seen {d / 1e9:.1f}s)", KEYFRAME_RGB)
        else:
            tile = cv2.copyMakeBorder(
                tile, border, border, border, border, cv2.BORDER_CONSTANT, value=(255, 255, 255)
            )
            tile = _label(tile, f"t={t / 1e9:.1f}s", (40, 40, 40))
        tiles.append(tile)
    gap = np.full((tiles[0].shape[0], 4, 3), 255, np.uint8)
    row: list[np.ndarray] = []
    for tile in tiles:
        row += [tile, gap]
    return np.concatenate(row[:-1], axis=1)


def save_episode_media(out_dir: Path, res: EpisodeResult, cameras: Sequence[str]) -> list[Path]:
    """Write `episode_<seed>.mp4` and `filmstrip_<seed>.png` for `res` (frames kept)."""
    if not res.frames:
        return []
    out_dir.mkdir(parents=True, exist_ok=True)
    cams = [c for c in cameras if c in res.frames[0][1]] or list(res.frames[0][1])
    comp = [(t, side_by_side(imgs, cams)) for t, imgs in res.frames]
    video = write_video(out_dir / f"episode_{res.seed}.mp4", [c for _, c in comp])
    strip = filmstrip(comp, [(k.t_ns, k.detected_ns) for k in res.keyframes])
    png = out_dir / f"filmstrip_{res.seed}.png"
    if not cv2.imwrite(str(png), np.ascontiguousarray(strip[..., ::-1])):
        raise OSError(f"{png}: cannot write the filmstrip")
    return [video, png]
