"""Small real ALOHA HDF5 files and LeRobot datasets for tests, written with h5py, pyarrow, PyAV.

Every camera frame is flat gray at `frame_level(episode, row, cam)` (plus a faint gradient),
so a decoded frame's mean tells which row it is, through lossy H.264 too.

- `write_aloha(path, spec)`: the ALOHA recorder layout (`/observations/images/<cam>` raw
  (T, H, W, 3) or JPEG rows with `/compress_len`, `qpos`, `qvel`, `effort`, `/action`, attrs
  `sim`, `compress`, optionally `control_rate_hz`).
- `write_lerobot(root, spec)`: a LeRobot dataset in the v2.1/v2.0 layout (one parquet and one
  MP4 per camera per episode, `meta/episodes.jsonl`) or the v3.0 layout (all episodes in
  `file-000.parquet` / one MP4 per camera, `meta/episodes/chunk-000/file-000.parquet` with
  `from_timestamp`/`to_timestamp`).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import cv2
import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

ALOHA_CAMS = ("cam_high", "cam_left_wrist", "cam_low", "cam_right_wrist")


def frame_level(episode: int, row: int, cam: int) -> int:
    """Gray level of a frame: 9 levels apart from its neighbours, so rows stay distinct."""
    return 20 + (row * 9 + episode * 50 + cam * 23) % 210


def frame_image(level: int, h: int, w: int) -> np.ndarray:
    """(h, w, 3) uint8: flat `level` with a faint horizontal ramp (0..3)."""
    img = np.full((h, w, 3), level, np.uint8)
    img += (np.arange(w) * 4 // w).astype(np.uint8)[None, :, None]
    return img


_NOISE: dict[tuple[int, int], np.ndarray] = {}


def textured_image(level: int, row: int, h: int, w: int) -> np.ndarray:
    """(h, w, 3) uint8: `level` plus a fixed noise texture that moves 2 px per row, so that
    video frames cost what camera frames cost to decode (flat frames cost almost nothing)."""
    if (h, w) not in _NOISE:
        _NOISE[(h, w)] = np.random.default_rng(0).integers(-24, 25, (h, w * 2, 3))
    tex = np.roll(_NOISE[(h, w)], 2 * row, axis=1)[:, :w]
    return np.clip(tex + level, 0, 255).astype(np.uint8)


def level_of(rgb: np.ndarray) -> float:
    return float(rgb.astype(np.float64).mean() - 1.5)


# ---------------------------------------------------------------- ALOHA


@dataclass(frozen=True)
class AlohaSpec:
    steps: int = 100
    cams: tuple[str, ...] = ("cam_high", "cam_left_wrist")
    compress: bool = False
    size: tuple[int, int] = (48, 64)  # (H, W)
    joints: int = 14
    rate_hz: float | None = None  # written as attr control_rate_hz when set
    sim: bool = False
    episode: int = 0


def qpos_at(step: int, joints: int) -> np.ndarray:
    return np.asarray([0.01 * step + 0.1 * j for j in range(joints)], np.float64)


def action_at(step: int, joints: int) -> np.ndarray:
    return qpos_at(step, joints) + 0.5


def write_aloha(path: Path, spec: AlohaSpec = AlohaSpec()) -> Path:
    h, w = spec.size
    t = spec.steps
    path.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(path, "w") as f:
        f.attrs["sim"] = spec.sim
        f.attrs["compress"] = spec.compress
        if spec.rate_hz is not None:
            f.attrs["control_rate_hz"] = spec.rate_hz
        obs = f.create_group("observations")
        imgs = obs.create_group("images")
        frames = {
            cam: [frame_image(frame_level(spec.episode, i, c), h, w) for i in range(t)]
            for c, cam in enumerate(spec.cams)
        }
        if spec.compress:
            enc = {
                cam: [
                    cv2.imencode(".jpg", cv2.cvtColor(im, cv2.COLOR_RGB2BGR))[1].tobytes()
                    for im in ims
                ]
                for cam, ims in frames.items()
            }
            pad = max(len(b) for rows in enc.values() for b in rows) + 37
            lens = np.zeros((len(spec.cams), t), np.int64)
            for c, cam in enumerate(spec.cams):
                arr = np.zeros((t, pad), np.uint8)
                for i, b in enumerate(enc[cam]):
                    arr[i, : len(b)] = np.frombuffer(b, np.uint8)
                    lens[c, i] = len(b)
                imgs.create_dataset(cam, data=arr, chunks=(1, pad))
            f.create_dataset("compress_len", data=lens)
        else:
            for cam, ims in frames.items():
                imgs.create_dataset(cam, data=np.stack(ims), chunks=(1, h, w, 3))
        qpos = np.stack([qpos_at(i, spec.joints) for i in range(t)])
        obs.create_dataset("qpos", data=qpos)
        obs.create_dataset("qvel", data=np.full_like(qpos, 0.5))
        obs.create_dataset("effort", data=np.zeros_like(qpos))
        f.create_dataset("action", data=np.stack([action_at(i, spec.joints) for i in range(t)]))
    return path


# ---------------------------------------------------------------- LeRobot


@dataclass(frozen=True)
class LeRobotSpec:
    version: str = "v2.1"
    episodes: int = 2
    cams: tuple[str, ...] = ("cam_high", "cam_left_wrist")
    duration_s: float = 3.0
    fps: int = 10
    size: tuple[int, int] = (48, 64)  # (H, W)
    dims: int = 6
    gop: int = 10
    codec: str = "libx264"
    task: str = "open the drawer"
    textured: bool = False  # benchmark content (see `textured_image`) instead of flat frames
    #: cameras stored as PNG bytes in the rows (`image` features) instead of MP4 (`video`)
    image_cams: tuple[str, ...] = ()


def video_key(cam: str) -> str:
    return f"observation.images.{cam}"


def state_at(episode: int, row: int, dims: int) -> list[float]:
    return [episode + 0.01 * row + 0.1 * d for d in range(dims)]


def _encode(path: Path, images: Iterable[np.ndarray], spec: LeRobotSpec) -> None:
    fps, gop, codec = spec.fps, spec.gop, spec.codec
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as out:
        s: Any = out.add_stream(codec, rate=fps)
        h, w = spec.size
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.codec_context.gop_size = gop
        s.time_base = Fraction(1, fps)
        if codec == "libx264":
            s.codec_context.options = {"crf": "18", "preset": "ultrafast"}
        elif codec == "libsvtav1":  # LeRobot's AV1 encoder; its fastest preset for tests
            s.codec_context.options = {"crf": "30", "preset": "12"}
        for i, im in enumerate(images):
            fr = av.VideoFrame.from_ndarray(im, format="rgb24")
            fr.pts = i
            out.mux(s.encode(fr))
        out.mux(s.encode(None))


def _rows(spec: LeRobotSpec, episode: int, first_index: int) -> pa.Table:
    n = round(spec.duration_s * spec.fps)
    vec = pa.list_(pa.float32())
    h, w = spec.size
    images = {
        video_key(cam): pa.array(
            [
                {
                    "bytes": cv2.imencode(
                        ".png", frame_image(frame_level(episode, i, len(spec.cams) + c), h, w)
                    )[1].tobytes(),
                    "path": None,
                }
                for i in range(n)
            ],
            pa.struct([("bytes", pa.binary()), ("path", pa.string())]),
        )
        for c, cam in enumerate(spec.image_cams)
    }
    return pa.table(
        {
            **images,
            "observation.state": pa.array([state_at(episode, i, spec.dims) for i in range(n)], vec),
            "action": pa.array(
                [[v + 0.5 for v in state_at(episode, i, spec.dims)] for i in range(n)], vec
            ),
            "timestamp": pa.array([i / spec.fps for i in range(n)], pa.float32()),
            "frame_index": pa.array(range(n), pa.int64()),
            "episode_index": pa.array([episode] * n, pa.int64()),
            "index": pa.array(range(first_index, first_index + n), pa.int64()),
            "task_index": pa.array([0] * n, pa.int64()),
        }
    )


def _features(spec: LeRobotSpec) -> dict[str, object]:
    h, w = spec.size
    feats: dict[str, object] = {
        "observation.state": {"dtype": "float32", "shape": [spec.dims], "names": None},
        "action": {"dtype": "float32", "shape": [spec.dims], "names": None},
    }
    for cam in spec.cams:
        feats[video_key(cam)] = {
            "dtype": "video",
            "shape": [h, w, 3],
            "names": ["height", "width", "channels"],
            "info": {
                "video.fps": float(spec.fps),
                "video.height": h,
                "video.width": w,
                "video.codec": "h264" if spec.codec == "libx264" else spec.codec,
                "video.pix_fmt": "yuv420p",
                "video.is_depth_map": False,
                "has_audio": False,
            },
        }
    for cam in spec.image_cams:
        feats[video_key(cam)] = {
            "dtype": "image",
            "shape": [h, w, 3],
            "names": ["height", "width", "channel"],
        }
    for name, dtype in (
        ("timestamp", "float32"),
        ("frame_index", "int64"),
        ("episode_index", "int64"),
        ("index", "int64"),
        ("task_index", "int64"),
    ):
        feats[name] = {"dtype": dtype, "shape": [1], "names": None}
    return feats


def write_lerobot(root: Path, spec: LeRobotSpec = LeRobotSpec()) -> Path:
    """A dataset of `spec.episodes` episodes under `root`; returns `root`."""
    h, w = spec.size
    n = round(spec.duration_s * spec.fps)
    (root / "meta").mkdir(parents=True, exist_ok=True)
    tables = [_rows(spec, e, e * n) for e in range(spec.episodes)]

    def frames(e: int, c: int) -> Iterator[np.ndarray]:
        for i in range(n):
            level = frame_level(e, i, c)
            yield textured_image(level, i, h, w) if spec.textured else frame_image(level, h, w)

    info: dict[str, object] = {
        "codebase_version": spec.version,
        "robot_type": "aloha",
        "total_episodes": spec.episodes,
        "total_frames": n * spec.episodes,
        "total_tasks": 1,
        "chunks_size": 1000,
        "fps": spec.fps,
        "splits": {"train": f"0:{spec.episodes}"},
        "features": _features(spec),
    }
    if spec.version.startswith("v2"):
        info.update(
            total_videos=spec.episodes * len(spec.cams),
            total_chunks=1,
            data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
            video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4",
        )
        for e, table in enumerate(tables):
            p = root / "data" / "chunk-000" / f"episode_{e:06d}.parquet"
            p.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, p)
            for cam in spec.cams:
                vp = root / "videos" / "chunk-000" / video_key(cam) / f"episode_{e:06d}.mp4"
                _encode(vp, frames(e, spec.cams.index(cam)), spec)
        lines = [
            json.dumps({"episode_index": e, "tasks": [spec.task], "length": n})
            for e in range(spec.episodes)
        ]
        (root / "meta" / "episodes.jsonl").write_text("\n".join(lines) + "\n")
        (root / "meta" / "tasks.jsonl").write_text(
            json.dumps({"task_index": 0, "task": spec.task}) + "\n"
        )
    else:
        info.update(
            data_files_size_in_mb=100,
            video_files_size_in_mb=200,
            data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
            video_path="videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        )
        p = root / "data" / "chunk-000" / "file-000.parquet"
        p.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.concat_tables(tables), p)
        for cam in spec.cams:
            vp = root / "videos" / video_key(cam) / "chunk-000" / "file-000.mp4"
            c = spec.cams.index(cam)
            _encode(vp, (im for e in range(spec.episodes) for im in frames(e, c)), spec)
        cols: dict[str, list[object]] = {
            "episode_index": list(range(spec.episodes)),
            "tasks": [[spec.task]] * spec.episodes,
            "length": [n] * spec.episodes,
            "data/chunk_index": [0] * spec.episodes,
            "data/file_index": [0] * spec.episodes,
            "dataset_from_index": [e * n for e in range(spec.episodes)],
            "dataset_to_index": [(e + 1) * n for e in range(spec.episodes)],
        }
        for cam in spec.cams:
            k = video_key(cam)
            cols[f"videos/{k}/chunk_index"] = [0] * spec.episodes
            cols[f"videos/{k}/file_index"] = [0] * spec.episodes
            cols[f"videos/{k}/from_timestamp"] = [e * n / spec.fps for e in range(spec.episodes)]
            cols[f"videos/{k}/to_timestamp"] = [
                (e + 1) * n / spec.fps for e in range(spec.episodes)
            ]
        ep = root / "meta" / "episodes" / "chunk-000" / "file-000.parquet"
        ep.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.table(cols), ep)
        pq.write_table(
            pa.table({"task_index": [0], "task": [spec.task]}), root / "meta" / "tasks.parquet"
        )
    (root / "meta" / "info.json").write_text(json.dumps(info, indent=4))
    return root


# ---------------------------------------------------------------- sidecars


def write_keyframes(
    episode: Path,
    task_name: str,
    keyframes_ns: tuple[int, ...],
    out_dir: Path | None = None,
    root: Path | None = None,
) -> Path:
    """A complete sidecar for `episode` (its current sha256) with the given keyframe times."""
    from data_schemas.hashing import episode_sha256
    from data_schemas.readers import open_episode
    from data_schemas.sidecar import (
        EpisodeRef,
        Keyframe,
        LabelerInfo,
        Query,
        Sidecar,
        TaskRef,
        save,
        sidecar_path,
    )
    from data_schemas.tasks import get_task

    task = get_task(task_name)
    with open_episode(episode) as ep:
        start, end = ep.start_ns, ep.end_ns
        steps = [ep.step_at(t) for t in keyframes_ns]
    side = Sidecar(
        episode=EpisodeRef(episode.name, episode_sha256(episode), start, end),
        task=TaskRef(task.name, task.prompt_sha256),
        detector=LabelerInfo("openai", "fake-vl", 1.0, ("/cam_left_wrist",)),
        queries=tuple(Query(t, "yes", "YES", 1.0) for t in keyframes_ns),
        keyframes=tuple(Keyframe(t, s, "vlm") for t, s in zip(keyframes_ns, steps, strict=True)),
        complete=True,
    )
    path = sidecar_path(episode, task.name, out_dir, root)
    path.parent.mkdir(parents=True, exist_ok=True)
    save(path, side, None)
    return path
