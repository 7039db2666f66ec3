"""Episodes of any format (MCAP, ROS 1/2 bags, ALOHA HDF5) as a new LeRobot v3.0 dataset.

`export_episodes` writes `dest/<name>/` (see `labeler.lerobot_v3` for the files) from the
episodes found under one folder, with the keyframes of their sidecars:

- rows are the action stream's messages (the step timeline), `timestamp` the time since
  the episode's first action (s); `action` is that message's vector, `observation.state`
  the newest proprio message at or before the row, each camera's frame the newest at or
  before it (the first one for rows before it), the rules `bpp-train` samples with;
- the streams are picked as `bpp-train` picks them (`data_schemas.streams`: the
  `--action-topic`, `--proprio-topic`, `--camera` names or the conventional topics, two
  candidates refused), the same for every episode;
- `bpp_keyframe_<task>` is True on the newest row at or before each keyframe (the
  sidecar's step), and `meta/bpp_keyframes_<task>.parquet` lists the keyframes as the
  LeRobot copy export writes them, their `t_ns` on the exported clock (ns since the first
  row), so that `bpp-train` on the export reads the same keyframe times
  (`data_schemas.readers.lerobot_keyframes`);
- `fps` is the first episode's median action rate, rounded; rows off its 1/fps grid keep
  their times (the video then has those presentation times).

Where the action, proprio and camera streams share one rate and clock (bpp-sim recordings
with equal rates, ALOHA files), `bpp-train` on the export reads the same actions, proprio
and keyframes as on the source and the frames through lossy video. Other streams
(`/bpp/ground_truth`, `/tf`, depth) are not exported; the source's metadata records are
kept per episode in `meta/episodes` (`bpp/metadata`).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from data_schemas.episode import TRANSPORTS, Episode, newest_at_or_before, vector_from_msg
from data_schemas.errors import EpisodeError
from data_schemas.readers import open_episode
from data_schemas.readers.lerobot_keyframes import column_name, events_path, labeled_metadata
from data_schemas.streams import Sources, episode_sources, pick_sources
from labeler import lerobot_v3 as v3
from labeler.errors import ExportError

NS = 1_000_000_000
#: Frames fetched from a reader per call.
BLOCK = 64
#: Trailing topic parts that name an image transport or stream, not the camera.
_NOT_CAMERA = frozenset({*TRANSPORTS, "image", "image_raw", "image_rect", "image_color", "rgb"})
KEYFRAME_METADATA = "bpp.keyframes"


@dataclass(frozen=True)
class StreamFlags:
    """`--action-topic`, `--proprio-topic` (None: the default rule) and `--camera` names."""

    action: str | None = None
    proprio: str | None = None
    cameras: tuple[str, ...] = ()


@dataclass(frozen=True)
class Exported:
    """What `export_episodes` wrote: the dataset folder, episodes, rows, keyframes, fps,
    cameras (topic -> feature key) and the action and proprio topics."""

    path: Path
    episodes: int
    frames: int
    keyframes: int
    fps: int
    cameras: dict[str, str]
    sources: Sources
    #: camera topic -> its median frame rate in the first episode, Hz.
    camera_hz: dict[str, float] = field(default_factory=dict)

    def slow_cameras(self) -> list[str]:
        """The cameras more than 2% slower than the rows (their frames repeat on rows)."""
        return [t for t, hz in self.camera_hz.items() if hz < 0.98 * self.fps]


def camera_key(topic: str) -> str:
    """`observation.images.<camera>`: `/cam_top/image/compressed` -> `cam_top`, `/cam_high`
    -> `cam_high` (transport and stream parts dropped, the rest joined by `_`)."""
    parts = [p for p in topic.strip("/").split("/") if p]
    while len(parts) > 1 and parts[-1] in _NOT_CAMERA:
        parts.pop()
    return "observation.images." + "_".join(parts or ["camera"])


def _vectors(ep: Episode, topic: str) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(S,) int64 log times (ns), (S, D) float32 vectors of `topic`, and the joint names
    of its first message (empty when it has none of length D)."""
    times, rows, names = [], [], []
    for t, msg in ep.reader.iter_topic(topic):
        times.append(t)
        rows.append(vector_from_msg(msg))
        if len(rows) == 1:
            names = [str(n) for n in getattr(msg, "name", None) or []]
    if not rows:
        raise EpisodeError(f"{ep.path}: {ep.own_name(topic)} has no messages")
    dims = {r.shape[0] for r in rows}
    if len(dims) != 1:
        raise EpisodeError(
            f"{ep.path}: {ep.own_name(topic)} messages have different lengths {sorted(dims)}"
        )
    vec = np.stack(rows).astype(np.float32)
    return np.asarray(times, np.int64), vec, names if len(names) == vec.shape[1] else []


def _frames(ep: Episode, topic: str, at_ns: np.ndarray) -> Iterator[np.ndarray]:
    """(H, W, 3) uint8 RGB frames of `topic` logged at `at_ns` (ns), in order; fetched
    `BLOCK` distinct frames at a time."""
    for s in range(0, len(at_ns), BLOCK):
        block = [int(t) for t in at_ns[s : s + BLOCK]]
        got = ep.frames(topic, block)
        decoded: dict[int, np.ndarray] = {}
        for t in block:
            if t not in decoded:
                decoded[t] = got[t].rgb()
            yield decoded[t]


def _rate_hz(times_ns: np.ndarray) -> float:
    """The median rate of (S,) times (ns), Hz (0 for fewer than two)."""
    if len(times_ns) < 2:
        return 0.0
    return NS / float(np.median(np.diff(times_ns)))


def rate_fps(times_ns: np.ndarray) -> int:
    """The median rate of (S,) times (ns), rounded to whole frames per second (>= 1)."""
    if len(times_ns) < 2:
        return 1
    return max(1, round(NS / float(np.median(np.diff(times_ns)))))


@dataclass
class _Dataset:
    """The dataset being written: its videos, rows, events and statistics so far."""

    tmp: Path
    codec: str
    fps: int = 0
    first: Sources | None = None
    keys: dict[str, str] | None = None  # camera topic -> feature key
    names: tuple[list[str], list[str]] = ([], [])
    videos: dict[str, v3.VideoOut] | None = None
    den: int = 0
    camera_hz: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.rows: list[v3.EpisodeRows] = []
        self.events: list[dict[str, Any]] = []
        self.labeled: list[int] = []  # indices of the episodes that had a sidecar
        self.spans: dict[str, list[tuple[float, float]]] = {}
        self.stats: list[dict[str, dict[str, Any]]] = []
        self.sizes: dict[str, tuple[int, int]] = {}


def export_episodes(
    items: Sequence[Any],
    task: str,
    out: Path,
    flags: StreamFlags,
    codec: str = "av1",
    on_episode: Callable[[Path], None] | None = None,
) -> Exported:
    """Write the episodes of `items` (`labeler.export.LabeledEpisode`s, any format but
    LeRobot) as the LeRobot v3.0 dataset `out`; `on_episode(path)` after each one (a
    progress line). Raises `ExportError`/`BppError`; a failed export leaves nothing behind."""
    from labeler.export import _new_folders, _undo, write_error

    if out.exists():
        raise ExportError(f"{out}: already exists; remove it or pick another --dest")
    folders = _new_folders(out.parent)
    tmp = out.with_name(f".{out.name}.part")
    ds = _Dataset(tmp, codec)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        for e, item in enumerate(items):
            _add_episode(ds, e, item, task, flags)
            if on_episode is not None:
                on_episode(item.path)
        for vo in (ds.videos or {}).values():
            vo.close()
        _write_files(ds, task)
        os.replace(tmp, out)
    except BaseException as exc:
        for vo in (ds.videos or {}).values():
            with contextlib.suppress(Exception):
                vo.close()
        _undo(tmp, folders)
        if isinstance(exc, OSError):
            raise write_error(out, exc) from None
        raise
    assert ds.first is not None and ds.keys is not None
    n_frames = sum(len(r.timestamps) for r in ds.rows)
    return Exported(
        out, len(ds.rows), n_frames, len(ds.events), ds.fps, ds.keys, ds.first, ds.camera_hz
    )


def _add_episode(ds: _Dataset, e: int, item: Any, task: str, flags: StreamFlags) -> None:
    """Append episode `e` (`item.path`, `item.sidecar`) to `ds`: rows, video frames,
    keyframe rows and events, statistics."""
    with open_episode(item.path) as ep:
        if ds.first is None:
            ds.first = pick_sources(ep, flags.action, flags.proprio, flags.cameras)
            src = ds.first
        else:
            src = episode_sources(ep, ds.first.cameras, flags.action, flags.proprio, ds.first)
        a_t, act, a_names = _vectors(ep, src.action)
        p_t, prop, p_names = _vectors(ep, src.proprio)
        if ds.keys is None:
            ds.keys = _camera_keys(src.cameras)
            ds.fps = rate_fps(a_t)
            ds.names = (a_names, p_names)
            ds.videos = {}
            ds.camera_hz = {t: _rate_hz(ep.topics[t].times_ns) for t in src.cameras}
        t0 = int(a_t[0])
        rel = (a_t - t0) / NS
        on_grid = bool(np.all(np.abs(rel * ds.fps - np.round(rel * ds.fps)) < 0.01))
        if not ds.den:
            ds.den = ds.fps if on_grid else ds.fps * 1000
        # Presentation times on the video's 1/den s clock (a later episode off the grid of
        # the first one's clock is put on it).
        ticks = np.round(rel * ds.den).astype(np.int64)
        timestamps = ticks / ds.den
        state = prop[np.maximum(newest_at_or_before(p_t, a_t), 0)]
        stats: dict[str, dict[str, Any]] = {}
        assert ds.videos is not None
        for topic, key in ds.keys.items():
            cam_t = ep.topics[topic].times_ns
            at = cam_t[np.maximum(newest_at_or_before(cam_t, a_t), 0)]
            if key not in ds.videos:
                path = ds.tmp / v3.V3_VIDEO.format(video_key=key, chunk_index=0, file_index=0)
                ds.videos[key] = v3.VideoOut(path, ds.codec, ds.fps, ds.den)
            vo = ds.videos[key]
            start = vo.next_pts
            try:
                sampled = vo.append((start + ticks).tolist(), _frames(ep, topic, at))
            except ValueError as exc:
                raise EpisodeError(f"{ep.path}: {ep.own_name(topic)}: {exc}") from None
            assert vo.size is not None
            ds.sizes[key] = vo.size
            from_s = start / ds.den
            ds.spans.setdefault(key, []).append((from_s, vo.next_pts / ds.den))
            stats[key] = v3.image_stats(sampled)
        marked = np.zeros(len(a_t), bool)
        sc = item.sidecar
        for k in sc.keyframes if sc is not None else ():
            r = max(0, newest_at_or_before(a_t, int(k.t_ns)))
            marked[r] = True
            ds.events.append(
                {
                    "episode_index": e,
                    "frame_index": r,
                    "timestamp": float(timestamps[r]),
                    "t_ns": int(k.t_ns) - t0,
                    "source": k.source,
                    "review_status": sc.review.status,
                }
            )
        metadata = {
            name: {str(k): str(v) for k, v in rec.items()}
            for name, rec in ep.index.metadata.items()
            if name != KEYFRAME_METADATA
        }
        episode_task = ep.metadata("bpp.episode").get("task") or task
        rows = v3.EpisodeRows(timestamps, act, state, marked, episode_task, metadata)
        col = column_name(task)
        for name, x in (
            ("action", act),
            ("observation.state", state),
            ("timestamp", timestamps[:, None]),
            ("frame_index", np.arange(len(a_t))[:, None]),
            ("episode_index", np.full((len(a_t), 1), e)),
            ("index", np.arange(len(a_t))[:, None] + sum(len(r.timestamps) for r in ds.rows)),
            (col, marked[:, None].astype(np.float64)),
        ):
            stats[name] = v3.vector_stats(x)
        ds.rows.append(rows)
        ds.stats.append(stats)
        if sc is not None:
            ds.labeled.append(e)


def _camera_keys(topics: Sequence[str]) -> dict[str, str]:
    """camera topic -> `observation.images.<camera>`, made unique by the full topic."""
    keys = {t: camera_key(t) for t in topics}
    if len(set(keys.values())) < len(keys):
        keys = {t: "observation.images." + t.strip("/").replace("/", "_") for t in topics}
    return keys


def _write_files(ds: _Dataset, task: str) -> None:
    """The data file, `meta/` and the events table of `ds` (videos are written already)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from labeler.export import _events_schema

    assert ds.keys is not None and ds.rows
    col = column_name(task)
    tasks = {t: i for i, t in enumerate(dict.fromkeys(r.task for r in ds.rows))}
    for r, st in zip(ds.rows, ds.stats, strict=True):
        st["task_index"] = v3.vector_stats(np.full((len(r.timestamps), 1), tasks[r.task]))
    features: dict[str, Any] = {
        "action": v3.vector_feature(ds.rows[0].action.shape[1], ds.names[0]),
        "observation.state": v3.vector_feature(ds.rows[0].state.shape[1], ds.names[1]),
    }
    for key in ds.keys.values():
        h, w = ds.sizes[key]
        features[key] = v3.video_feature(h, w, ds.codec, ds.fps)
    features.update(v3.INDEX_FEATURES)
    features[col] = {"dtype": "bool", "shape": [1], "names": None}
    n_frames = sum(len(r.timestamps) for r in ds.rows)
    data = ds.tmp / v3.V3_DATA.format(chunk_index=0, file_index=0)
    data.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(v3.data_table(ds.rows, tasks, col), data)
    meta = ds.tmp / "meta"
    eps = meta / "episodes" / "chunk-000" / "file-000.parquet"
    eps.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(v3.episodes_table(ds.rows, ds.spans, ds.stats), eps)
    pq.write_table(v3.tasks_table(tasks), meta / "tasks.parquet")
    robot = next((r.metadata.get("bpp.episode", {}).get("robot", "") for r in ds.rows), "")
    info = v3.info_json(features, ds.fps, len(ds.rows), n_frames, len(tasks), robot)
    (meta / "info.json").write_text(json.dumps(info, indent=4))
    stats = {f: v3.merge_stats([s[f] for s in ds.stats]) for f in ds.stats[0]}
    (meta / "stats.json").write_text(json.dumps(stats, indent=4))
    events = pa.Table.from_pylist(ds.events, schema=_events_schema(pa))
    events = events.replace_schema_metadata(labeled_metadata(ds.labeled))
    pq.write_table(events, events_path(ds.tmp, task))
