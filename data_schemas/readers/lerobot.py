"""LeRobot datasets (v2.0, v2.1, v3.0 on disk): each episode read as an episode of ours.

A dataset root (a folder with `meta/info.json`) holds many episodes; discovery lists each as
the virtual path `<root>/episode_<index:06d>` (see `lerobot_meta`), which `is_lerobot_episode`
recognizes and `LeRobotReader` opens. Topics, so that the episode looks like a bag:

- one image topic per camera feature, named after the camera: `observation.images.cam_high`
  -> `/cam_high`, `observation.images.cam_left_wrist` -> `/cam_left_wrist` (a "wrist"
  topic). `video` features are sensor_msgs Image rgb8 frames decoded from the MP4 with PyAV
  (only the requested ones: see `lerobot_video`); `image` features stored in the parquet
  rows are CompressedImage (their PNG/JPEG bytes as stored).
- `/joint_states` (JointState: position = `observation.state`, velocity =
  `observation.velocity`, effort = `observation.effort` when present) and `/action`
  (JointState, position = `action`).
- every other numeric column (a feature of a float or int dtype, not an index or the
  timestamp) as `/<key with dots as slashes>` (Float64MultiArray), so that `bpp-train
  --action-topic COLUMN` can name it: `observation.velocity` -> `/observation/velocity`.

Topics are known by their column names too (`StreamNames`): `action`, `observation.state`,
`observation.images.cam_high`.

An exported episode (`bpp-label export --to lerobot` from MCAP, bags, ALOHA) also has its
source's metadata records (`bpp.episode`: task vector, control rate, ...) from the
`bpp/metadata` column of `meta/episodes`.

Row i is logged at its `timestamp` (s from episode start) in ns, snapped to the 1/fps grid
when it lies within float32 noise of it (`snap_times`).
The content hash (`content_sha256`) covers the episode's rows (Arrow IPC bytes of its table)
and the MP4 packets of its span in each camera's file, so editing another episode of a
shared v3 file does not change it.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

import data_schemas.readers.lerobot_meta as meta
from data_schemas import messages as M
from data_schemas.episode import EpisodeIndex, StreamNames, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import translated_errors
from data_schemas.readers.lerobot_video import VideoFile

JOINT_TOPIC = "/joint_states"
ACTION_TOPIC = "/action"
METADATA_NAME = "lerobot.episode"
#: Per-episode column of `meta/episodes` holding the source episode's metadata records.
SOURCE_METADATA = "bpp/metadata"
_STATE = "observation.state"
_VELOCITY = "observation.velocity"
_EFFORT = "observation.effort"
_ACTION = "action"
#: Columns every LeRobot dataset has that are bookkeeping, not signals.
_INDEX_COLUMNS = frozenset({"timestamp", "frame_index", "episode_index", "index", "task_index"})
_NUMERIC = ("float", "int", "uint")


def is_lerobot_episode(p: Path) -> bool:
    return meta.parse_episode_path(p) is not None


def is_lerobot_root(p: Path) -> bool:
    return meta.is_dataset_root(p)


def dataset_episodes(root: Path) -> list[Path]:
    """The virtual episode paths of the dataset at `root`, in episode order."""
    return [meta.episode_path(root, i) for i in meta.episode_indices(root)]


def vector_topic(key: str) -> str:
    """A numeric column's topic: `observation.velocity` -> `/observation/velocity`."""
    return "/" + key.replace(".", "/")


def camera_topic(key: str) -> str:
    """`observation.images.cam_high` -> `/cam_high`; other keys: dots become slashes."""
    for prefix in ("observation.images.", "observation."):
        if key.startswith(prefix):
            return "/" + key[len(prefix) :].replace(".", "_")
    return "/" + key.replace(".", "/")


class LeRobotReader:
    """Reader for one episode of a LeRobot dataset, named by its virtual path."""

    format = "lerobot"

    def __init__(self, path: Path) -> None:
        self.path = path
        parsed = meta.parse_episode_path(path)
        if parsed is None:
            raise EpisodeError(
                f"{path}: not a LeRobot episode (expected <dataset>/episode_NNNNNN next to "
                "meta/info.json)"
            )
        self._root, self._index = parsed
        self._layout: meta.EpisodeLayout | None = None
        self._times: np.ndarray = np.zeros(0, np.int64)
        self._cams: dict[str, str] = {}  # topic -> feature key
        self._columns: dict[str, str] = {}  # topic -> numeric column (other than the two)
        self._videos: dict[Path, VideoFile] = {}
        self._table: Any = None

    @staticmethod
    def detect(path: Path) -> bool:
        return is_lerobot_episode(path)

    def layout(self) -> meta.EpisodeLayout:
        if self._layout is None:
            self._layout = meta.layout(self._root, self._index)
        return self._layout

    def video(self, key: str) -> VideoFile:
        span = self.layout().videos[key]
        if span.path not in self._videos:
            self._videos[span.path] = VideoFile(span.path, span.from_s, span.to_s)
        return self._videos[span.path]

    def close(self) -> None:
        for v in self._videos.values():
            v.close()
        self._videos.clear()
        self._table = None

    # -- index
    def index(self) -> EpisodeIndex:
        with translated_errors(self.path):
            return self._index_episode()

    def _rows(self) -> Any:
        if self._table is None:
            self._table = meta.read_rows(self.layout())
        return self._table

    def _index_episode(self) -> EpisodeIndex:
        lay = self.layout()
        table = self._rows()
        if "timestamp" not in table.column_names:
            raise EpisodeError(f"{lay.data_path}: no timestamp column; not a LeRobot episode")
        if table.num_rows == 0:
            raise EpisodeError(f"{self.path}: no rows in {lay.data_path}; copy the dataset again")
        ts = np.asarray(table.column("timestamp").to_numpy(zero_copy_only=False), np.float64)
        self._times = snap_times(ts, lay.fps)
        if np.any(np.diff(self._times) <= 0):
            raise EpisodeError(f"{self.path}: timestamps do not increase; the rows are corrupt")
        topics: dict[str, TopicInfo] = {}
        for key, feat in sorted(lay.features.items()):
            dtype = feat.get("dtype")
            if dtype == "video" and key in lay.videos:
                msgtype = M.IMAGE
            elif dtype == "image" and key in table.column_names:
                msgtype = M.COMPRESSED_IMAGE
            else:
                continue
            topic = camera_topic(key)
            self._cams[topic] = key
            topics[topic] = TopicInfo(topic, msgtype, self._times.copy())
        if _STATE in table.column_names:
            topics[JOINT_TOPIC] = TopicInfo(JOINT_TOPIC, M.JOINT_STATE, self._times.copy())
        if _ACTION in table.column_names:
            topics[ACTION_TOPIC] = TopicInfo(ACTION_TOPIC, M.JOINT_STATE, self._times.copy())
        for key, feat in sorted(lay.features.items()):
            topic = vector_topic(key)
            if (
                str(feat.get("dtype", "")).startswith(_NUMERIC)
                and key in table.column_names
                and key not in (_ACTION, _STATE, *_INDEX_COLUMNS)
                and topic not in topics
            ):
                self._columns[topic] = key
                topics[topic] = TopicInfo(topic, M.FLOAT64_ARRAY, self._times.copy())
        own = {ACTION_TOPIC: _ACTION, JOINT_TOPIC: _STATE, **self._cams, **self._columns}
        md = {
            "codebase_version": lay.version,
            "episode_index": str(lay.index),
            "fps": repr(lay.fps),
            "tasks": json.dumps(list(lay.tasks)),
            "robot_type": lay.robot_type,
            "cameras": json.dumps({t: k for t, k in sorted(self._cams.items())}),
            "data_path": str(lay.data_path),
        }
        return EpisodeIndex(
            self.path,
            self.format,
            topics,
            int(self._times[0]),
            int(self._times[-1]),
            {**self._source_metadata(), METADATA_NAME: md},
            StreamNames("column", "COLUMN", own, str(lay.data_path)),
        )

    def _source_metadata(self) -> dict[str, dict[str, str]]:
        """The metadata records of the episode an export came from (`bpp/metadata` in
        `meta/episodes`, JSON, written by `bpp-label export --to lerobot`), else none."""
        raw = meta.episodes_meta(self._root).get(self._index, {}).get(SOURCE_METADATA)
        try:
            recs = json.loads(raw) if isinstance(raw, str) else {}
        except ValueError:
            return {}
        if not isinstance(recs, dict):
            return {}
        return {
            str(n): {str(k): str(v) for k, v in r.items()}
            for n, r in recs.items()
            if isinstance(r, dict)
        }

    # -- fetch
    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        with translated_errors(self.path):
            return self._fetch(topic, times_ns)

    def _row_of(self, times_ns: Sequence[int]) -> list[tuple[int, int]]:
        want = np.asarray(sorted({int(t) for t in times_ns}), dtype=np.int64)
        idx = np.searchsorted(self._times, want)
        clipped = np.minimum(idx, len(self._times) - 1)
        ok = (idx < len(self._times)) & (self._times[clipped] == want)
        return [(int(t), int(i)) for t, i in zip(want[ok], idx[ok], strict=True)]

    def _fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        if not len(times_ns) or not len(self._times):
            return {}
        rows = self._row_of(times_ns)
        if topic in self._cams:
            return self._images(topic, rows)
        table = self._rows()
        if topic == ACTION_TOPIC and _ACTION in table.column_names:
            act = _matrix(table, _ACTION, rows)
            return {t: M.joint_state(t, [], act[k]) for k, (t, _) in enumerate(rows)}
        if topic == JOINT_TOPIC and _STATE in table.column_names:
            pos = _matrix(table, _STATE, rows)
            vel = _matrix(table, _VELOCITY, rows) if _VELOCITY in table.column_names else None
            eff = _matrix(table, _EFFORT, rows) if _EFFORT in table.column_names else None
            return {
                t: M.joint_state(
                    t, [], pos[k], () if vel is None else vel[k], () if eff is None else eff[k]
                )
                for k, (t, _) in enumerate(rows)
            }
        if topic in self._columns:
            vec = _matrix(table, self._columns[topic], rows)
            return {t: M.float64_array(vec[k]) for k, (t, _) in enumerate(rows)}
        return {}

    def _images(self, topic: str, rows: list[tuple[int, int]]) -> dict[int, Any]:
        key = self._cams[topic]
        lay = self.layout()
        if key not in lay.videos:  # image feature: encoded bytes in the rows
            col = self._rows().column(key)
            out = {}
            for t, i in rows:
                cell = col[i].as_py()
                data = cell.get("bytes") if isinstance(cell, dict) else cell
                if not isinstance(data, bytes | bytearray) or not data:
                    raise EpisodeError(f"{self.path}: {key} row {i} holds no image bytes")
                fmt = "png" if bytes(data[:4]) == b"\x89PNG" else "jpeg"
                out[t] = M.compressed_image(t, bytes(data), fmt)
            return out
        span = lay.videos[key]
        # Row i shows at from_s + timestamp_i on the file's clock; half a frame of tolerance.
        by_video_t = {span.from_s + t / 1e9: t for t, _ in rows}
        frames = self.video(key).frames_at(list(by_video_t), 0.5 / lay.fps)
        return {
            by_video_t[vt]: M.raw_image(by_video_t[vt], img, "rgb8") for vt, img in frames.items()
        }

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        times = [int(t) for t in self._times]
        step = 64 if topic in self._cams else max(1, len(times))
        for s in range(0, len(times), step):
            block = self.fetch(topic, times[s : s + step])
            for t in sorted(block):
                yield t, block[t]

    # -- content hash
    @staticmethod
    def content_sha256(path: Path) -> str:
        """sha256 of the episode's rows and video packets (see the module docstring)."""
        import pyarrow as pa

        reader = LeRobotReader(path)
        try:
            lay = reader.layout()
            h = hashlib.sha256()
            h.update(f"{lay.version}\0{lay.fps!r}\0{lay.index}\0".encode())
            sink = pa.BufferOutputStream()
            table = reader._rows().replace_schema_metadata(None)
            with pa.ipc.new_stream(sink, table.schema) as w:
                w.write_table(table)
            h.update(sink.getvalue().to_pybytes())
            for key in sorted(lay.videos):
                h.update(f"\0{key}\0".encode())
                reader.video(key).digest(h, 0.5 / lay.fps)
            return h.hexdigest()
        finally:
            reader.close()


def snap_times(ts: np.ndarray, fps: float) -> np.ndarray:
    """(N,) int64 ns from (N,) float s: timestamps within 1% of a frame period of the 1/fps grid
    (float32 storage noise) are put on it exactly, others kept as stored."""
    k = np.round(ts * fps)
    on_grid = np.abs(ts * fps - k) < 0.01
    exact = np.round(k * (1e9 / fps))
    return np.where(on_grid, exact, np.round(ts * 1e9)).astype(np.int64)


def _matrix(table: Any, column: str, rows: list[tuple[int, int]]) -> np.ndarray:
    """(len(rows), D) float64 of a list-valued (or scalar) column at the given rows."""
    col = table.column(column).take([i for _, i in rows])
    return np.asarray(col.to_pylist(), dtype=np.float64).reshape(len(rows), -1)
