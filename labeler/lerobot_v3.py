"""A LeRobot v3.0 dataset written from rows: parquet data, MP4 videos and `meta/`.

The layout LeRobot 0.4 writes (`codebase_version` "v3.0"), all episodes in one file each:

- `data/chunk-000/file-000.parquet`: per row `action` and `observation.state` (lists of
  float32; a float32 where the vector has one entry, as LeRobot stores shape [1]),
  `timestamp` (float32, s from the episode's first row), `frame_index`, `episode_index`,
  `index`, `task_index` (int64) and the keyframe column `bpp_keyframe_<task>` (bool);
- `videos/observation.images.<cam>/chunk-000/file-000.mp4`: one video per camera, the
  episodes one after the other (yuv420p; AV1 with libsvtav1 or H.264 with libx264, keyframe
  every 2 frames, as LeRobot encodes them), frame i of an episode at its
  `from_timestamp` + `timestamp_i`;
- `meta/info.json` (features with shapes, video info), `meta/stats.json` (min, max, mean,
  std, count, q01 ... q99 per feature; video stats per channel in [0, 1], shape (3, 1, 1)),
  `meta/tasks.parquet` (task strings as the pandas index, `task_index`),
  `meta/episodes/chunk-000/file-000.parquet` (per episode: tasks, length, data and video
  file indices, `from_timestamp`/`to_timestamp`, dataset_from/to_index, `stats/...`, and
  `bpp/metadata`, the source's metadata records as JSON).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from data_schemas.readers.lerobot import SOURCE_METADATA
from data_schemas.readers.lerobot_meta import V3_DATA, V3_VIDEO

VERSION = "v3.0"
#: `--video-codec` -> (PyAV encoder, `video.codec` as LeRobot records it, options).
CODECS: dict[str, tuple[str, str, dict[str, str]]] = {
    "av1": ("libsvtav1", "av1", {"g": "2", "crf": "30", "svtav1-params": "log-level=1"}),
    "h264": ("libx264", "h264", {"g": "2", "crf": "18", "preset": "veryfast"}),
}
QUANTILES = (1, 10, 50, 90, 99)
#: Frames per camera and episode that the video statistics sample (evenly spaced).
STAT_FRAMES = 100


@dataclass
class EpisodeRows:
    """One episode as LeRobot rows (N rows).

    `timestamps`: (N,) float64, s from the first row; `action`: (N, A) float32; `state`:
    (N, D) float32; `keyframe`: (N,) bool; `task`: the episode's task string; `metadata`:
    the source's metadata records (name -> key -> value), kept in `bpp/metadata`.
    """

    timestamps: np.ndarray
    action: np.ndarray
    state: np.ndarray
    keyframe: np.ndarray
    task: str
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)


def vector_stats(x: np.ndarray) -> dict[str, list[float] | list[int]]:
    """LeRobot's statistics of (N, D) values over rows: each a list over D (count: [N])."""
    x = np.asarray(x, np.float64).reshape(len(x), -1)
    out: dict[str, list[float] | list[int]] = {
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "count": [len(x)],
    }
    for q in QUANTILES:
        out[f"q{q:02d}"] = np.quantile(x, q / 100, axis=0).tolist()
    return out


def image_stats(frames: np.ndarray) -> dict[str, Any]:
    """LeRobot's statistics of (F, H, W, 3) uint8 frames: per channel over pixels, in [0, 1],
    each (3, 1, 1) as nested lists (count: [F])."""
    px = frames.reshape(-1, 3).astype(np.float64) / 255.0
    st = vector_stats(px)
    out: dict[str, Any] = {k: [[[v]] for v in vals] for k, vals in st.items() if k != "count"}
    out["count"] = [len(frames)]
    return out


def merge_stats(parts: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Dataset statistics from per-episode ones: min/max exact, mean/std pooled by count,
    quantiles the count-weighted mean of the episodes' (as LeRobot aggregates them)."""
    n = np.asarray([p["count"][0] for p in parts], np.float64)
    w = (n / n.sum()).reshape(-1, *([1] * np.asarray(parts[0]["mean"]).ndim))
    mean = np.stack([np.asarray(p["mean"]) for p in parts])
    std = np.stack([np.asarray(p["std"]) for p in parts])
    pooled = (w * mean).sum(0)
    var = (w * (std**2 + (mean - pooled) ** 2)).sum(0)
    out: dict[str, Any] = {
        "min": np.min([np.asarray(p["min"]) for p in parts], 0).tolist(),
        "max": np.max([np.asarray(p["max"]) for p in parts], 0).tolist(),
        "mean": pooled.tolist(),
        "std": np.sqrt(var).tolist(),
        "count": [int(n.sum())],
    }
    for q in QUANTILES:
        k = f"q{q:02d}"
        out[k] = (w * np.stack([np.asarray(p[k]) for p in parts])).sum(0).tolist()
    return out


class VideoOut:
    """One camera's MP4: the episodes' frames appended in order, pts on a 1/`den` s clock."""

    def __init__(self, path: Path, codec: str, fps: int, den: int) -> None:
        import av

        self.path = path
        self.codec = codec
        self.fps = fps
        self.den = den
        path.parent.mkdir(parents=True, exist_ok=True)
        self._out: Any = av.open(str(path), "w")
        self._stream: Any = None
        self.size: tuple[int, int] | None = None  # (H, W)
        #: Start of the next episode, in 1/den s.
        self.next_pts = 0

    def _open(self, h: int, w: int) -> None:
        encoder, _, options = CODECS[self.codec]
        s = self._out.add_stream(encoder, rate=self.fps)
        s.width, s.height, s.pix_fmt = w, h, "yuv420p"
        s.time_base = Fraction(1, self.den)
        s.codec_context.time_base = Fraction(1, self.den)
        s.codec_context.options = dict(options)
        s.codec_context.gop_size = int(options["g"])
        self._stream = s
        self.size = (h, w)

    def append(self, pts: Sequence[int], frames: Iterable[np.ndarray]) -> np.ndarray:
        """Encode `frames` ((H, W, 3) uint8 RGB, odd sizes padded by one edge pixel to the
        even size yuv420p needs) at `pts` (1/den s). Returns the frames sampled for the
        statistics, (F, H, W, 3) uint8."""
        import av

        take = set(np.linspace(0, len(pts) - 1, min(len(pts), STAT_FRAMES)).astype(int).tolist())
        sampled = []
        for i, (p, rgb) in enumerate(zip(pts, frames, strict=True)):
            rgb = even(rgb)
            if self._stream is None:
                self._open(*rgb.shape[:2])
            if rgb.shape[:2] != self.size:
                raise ValueError(f"frame size {rgb.shape[:2]} differs from {self.size}")
            fr = av.VideoFrame.from_ndarray(np.ascontiguousarray(rgb), format="rgb24")
            fr.pts = int(p)
            self._out.mux(self._stream.encode(fr))
            if i in take:
                sampled.append(rgb)
        self.next_pts = int(pts[-1]) + self.den // self.fps if len(pts) else self.next_pts
        return np.stack(sampled)

    def close(self) -> None:
        if self._stream is not None:
            self._out.mux(self._stream.encode(None))
        self._out.close()


def even(rgb: np.ndarray) -> np.ndarray:
    """(H, W, 3) padded by repeating the last row/column where H or W is odd."""
    h, w = rgb.shape[:2]
    if h % 2 or w % 2:
        rgb = np.pad(rgb, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    return rgb


def vector_feature(dims: int, names: Sequence[str] | None = None) -> dict[str, Any]:
    return {"dtype": "float32", "shape": [dims], "names": list(names) if names else None}


def video_feature(h: int, w: int, codec: str, fps: int) -> dict[str, Any]:
    return {
        "dtype": "video",
        "shape": [h, w, 3],
        "names": ["height", "width", "channels"],
        "info": {
            "video.height": h,
            "video.width": w,
            "video.codec": CODECS[codec][1],
            "video.pix_fmt": "yuv420p",
            "video.is_depth_map": False,
            "video.fps": fps,
            "video.channels": 3,
            "has_audio": False,
        },
    }


INDEX_FEATURES = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


def info_json(
    features: dict[str, Any], fps: int, n_episodes: int, n_frames: int, n_tasks: int, robot: str
) -> dict[str, Any]:
    return {
        "codebase_version": VERSION,
        "robot_type": robot or None,
        "total_episodes": n_episodes,
        "total_frames": n_frames,
        "total_tasks": n_tasks,
        "chunks_size": 1000,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps,
        "splits": {"train": f"0:{n_episodes}"},
        "data_path": V3_DATA,
        "video_path": V3_VIDEO if any(f["dtype"] == "video" for f in features.values()) else None,
        "features": features,
    }


def data_table(rows: Sequence[EpisodeRows], tasks: dict[str, int], keyframe_col: str) -> Any:
    """All episodes' rows as one pyarrow Table (the data file's columns, see the module)."""
    import pyarrow as pa

    vec = pa.list_(pa.float32())
    cols: dict[str, list[Any]] = {k: [] for k in ("action", "observation.state")}
    scalars: dict[str, list[np.ndarray]] = {k: [] for k in (*INDEX_FEATURES, keyframe_col)}
    start = 0
    for e, r in enumerate(rows):
        n = len(r.timestamps)
        cols["action"].extend(np.asarray(r.action, np.float32).tolist())
        cols["observation.state"].extend(np.asarray(r.state, np.float32).tolist())
        scalars["timestamp"].append(np.asarray(r.timestamps, np.float32))
        scalars["frame_index"].append(np.arange(n, dtype=np.int64))
        scalars["episode_index"].append(np.full(n, e, np.int64))
        scalars["index"].append(np.arange(start, start + n, dtype=np.int64))
        scalars["task_index"].append(np.full(n, tasks[r.task], np.int64))
        scalars[keyframe_col].append(np.asarray(r.keyframe, bool))
        start += n

    def column(values: list[list[float]]) -> Any:
        # LeRobot stores a feature of shape [1] as a scalar (`datasets.Value`), not a list.
        if values and len(values[0]) == 1:
            return pa.array([v[0] for v in values], pa.float32())
        return pa.array(values, vec)

    return pa.table(
        {
            "action": column(cols["action"]),
            "observation.state": column(cols["observation.state"]),
            **{k: pa.array(np.concatenate(v)) for k, v in scalars.items()},
        }
    )


def tasks_table(tasks: dict[str, int]) -> Any:
    """`meta/tasks.parquet` as pandas writes a DataFrame indexed by task (LeRobot reads the
    task string from the index)."""
    import pyarrow as pa

    names = sorted(tasks, key=tasks.__getitem__)
    table = pa.table({"task_index": pa.array([tasks[t] for t in names], pa.int64()), "task": names})
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def episodes_table(
    rows: Sequence[EpisodeRows],
    spans: dict[str, list[tuple[float, float]]],
    stats: Sequence[dict[str, dict[str, Any]]],
) -> Any:
    """`meta/episodes/chunk-000/file-000.parquet`: one row per episode (see the module).
    `spans`: video key -> (from_timestamp, to_timestamp) s per episode; `stats`: per episode,
    feature -> its statistics."""
    import pyarrow as pa

    n = [len(r.timestamps) for r in rows]
    ends = np.cumsum(n).tolist()
    cols: dict[str, Any] = {
        "episode_index": list(range(len(rows))),
        "tasks": [[r.task] for r in rows],
        "length": n,
        "data/chunk_index": [0] * len(rows),
        "data/file_index": [0] * len(rows),
        "dataset_from_index": [e - k for e, k in zip(ends, n, strict=True)],
        "dataset_to_index": ends,
    }
    for key, sp in sorted(spans.items()):
        cols[f"videos/{key}/chunk_index"] = [0] * len(rows)
        cols[f"videos/{key}/file_index"] = [0] * len(rows)
        cols[f"videos/{key}/from_timestamp"] = [a for a, _ in sp]
        cols[f"videos/{key}/to_timestamp"] = [b for _, b in sp]
    cols["meta/episodes/chunk_index"] = [0] * len(rows)
    cols["meta/episodes/file_index"] = [0] * len(rows)
    for feat in sorted(stats[0]) if stats else []:
        for k in stats[0][feat]:
            cols[f"stats/{feat}/{k}"] = [s[feat][k] for s in stats]
    cols[SOURCE_METADATA] = [json.dumps(r.metadata, sort_keys=True) for r in rows]
    return pa.table(cols)
