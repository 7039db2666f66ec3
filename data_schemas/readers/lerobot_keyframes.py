"""Keyframes that `bpp-label export --to lerobot` wrote into a LeRobot dataset, read back.

The export marks each keyframe's row in the per-frame bool column `bpp_keyframe_<task>`
(the newest row at or before the keyframe's time) and lists the keyframes in the events
table `meta/bpp_keyframes_<task>.parquet` (episode_index, frame_index, timestamp s, t_ns,
source, review_status). `exported_keyframes` reads the column, the truth of which rows are
keyframes, and takes each marked row's exact query time `t_ns` (ns, the dataset's clock)
from the events table where the table names that row; a marked row the table does not
name (the column edited by hand, or the table left out) is at its row's time.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

import data_schemas.readers.lerobot_meta as meta
from data_schemas.errors import EpisodeError

COLUMN_PREFIX = "bpp_keyframe_"
EVENTS_PREFIX = "bpp_keyframes_"
#: Schema metadata key of the events table: the JSON list of the episode indices that had
#: a sidecar when exported (the others are unmarked, not "labeled with no keyframes").
LABELED_KEY = b"bpp.labeled_episodes"


def labeled_metadata(labeled: list[int]) -> dict[bytes, bytes]:
    """The events table's schema metadata naming the `labeled` episode indices."""
    return {LABELED_KEY: json.dumps(sorted(labeled)).encode()}


def column_name(task: str) -> str:
    """`bpp_keyframe_<task>`, the task name reduced to [a-z0-9_]."""
    return COLUMN_PREFIX + re.sub(r"[^a-z0-9_]", "_", task.lower())


def events_path(root: Path, task: str) -> Path:
    """`<root>/meta/bpp_keyframes_<task>.parquet`, the events table of `task`."""
    name = EVENTS_PREFIX + column_name(task).removeprefix(COLUMN_PREFIX)
    return root / "meta" / f"{name}.parquet"


def exported_keyframes(path: Path, task: str) -> np.ndarray | None:
    """(K,) int64 keyframe times, ns on the episode's clock (row i at `timestamp_i`), of the
    LeRobot episode `path` for `task`; None when `path` is no LeRobot episode, its dataset
    has no `bpp_keyframe_<task>` column, or the episode had no sidecar when it was exported
    (the events table's `LABELED_KEY`). Raises `EpisodeError` for unreadable files."""
    from data_schemas.readers.lerobot import snap_times

    parsed = meta.parse_episode_path(path)
    if parsed is None:
        return None
    root, index = parsed
    col = column_name(task)
    info = meta.load_info(root)
    if col not in info["features"]:
        return None
    labeled, exact = _events(root, task, index)
    if not labeled:
        return None
    lay = meta.layout(root, index)
    rows = meta.read_rows(lay, ["frame_index", "timestamp", col])
    frames = rows.column("frame_index").to_numpy()
    marked = np.asarray(rows.column(col).to_numpy(zero_copy_only=False), bool)
    ts = snap_times(np.asarray(rows.column("timestamp").to_numpy(), np.float64), lay.fps)
    out = [
        t
        for f, row_t in zip(frames[marked], ts[marked], strict=True)
        for t in exact.get(int(f), [int(row_t)])
    ]
    return np.asarray(sorted(out), dtype=np.int64)


def _events(root: Path, task: str, index: int) -> tuple[bool, dict[int, list[int]]]:
    """Whether episode `index` was labeled when exported (True for tables that do not say:
    written before they did, or no table) and frame_index -> the t_ns (ns) of its keyframes
    on that row in the events table (a row may hold several)."""
    table_path = events_path(root, task)
    if not table_path.is_file():
        return True, {}
    pq = meta._pq()
    try:
        table = pq.read_table(table_path, columns=["episode_index", "frame_index", "t_ns"])
        raw = (table.schema.metadata or {}).get(LABELED_KEY)
        labeled = raw is None or index in json.loads(raw)
    except Exception as e:  # pyarrow raises ArrowInvalid, OSError, KeyError; json ValueError
        raise EpisodeError(
            f"{table_path}: unreadable ({type(e).__name__}); export the dataset again"
        ) from None
    out: dict[int, list[int]] = {}
    for r in table.to_pylist():
        if int(r["episode_index"]) == index:
            out.setdefault(int(r["frame_index"]), []).append(int(r["t_ns"]))
    return labeled, out
