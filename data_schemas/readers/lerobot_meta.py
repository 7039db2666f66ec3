"""Where one LeRobot episode lives on disk: `meta/info.json` plus the episode tables.

Layouts covered (`codebase_version` in `meta/info.json`):

- v2.0 / v2.1: one parquet file and one MP4 per camera per episode, paths from the
  `data_path` / `video_path` templates (`data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}
  .parquet`, `videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4`),
  episodes listed in `meta/episodes.jsonl`.
- v3.0: many episodes per file (`data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`,
  `videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`); `meta/episodes/
  chunk-*/file-*.parquet` gives each episode's data file and, per camera, its video file and
  `from_timestamp`/`to_timestamp` (s) inside it.

An episode of ours is the virtual path `<dataset root>/episode_<index:06d>` (no such file
exists); `episode_path(root, i)` and `parse_episode_path(p)` convert.
"""

from __future__ import annotations

import functools
import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from data_schemas.errors import EpisodeError
from data_schemas.readers.common import placeholder

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")
EPISODE_RE = re.compile(r"^episode_(\d{6,})$")
INFO = Path("meta") / "info.json"
V2_DATA = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
V2_VIDEO = "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
V3_DATA = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
V3_VIDEO = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"


@dataclass(frozen=True)
class VideoSpan:
    """One camera's frames of one episode: `path` (MP4), from `from_s` to `to_s` (s, file
    clock; `to_s` None: to the end of the file). Row i of the episode is at from_s + timestamp_i."""

    path: Path
    from_s: float
    to_s: float | None


@dataclass(frozen=True)
class EpisodeLayout:
    """One episode's files. `data_path` holds its rows (alone for v2, among others for v3)."""

    root: Path
    version: str
    index: int
    fps: float
    features: dict[str, Any]
    data_path: Path
    shared_data: bool
    videos: dict[str, VideoSpan]
    tasks: tuple[str, ...]
    robot_type: str


def is_dataset_root(p: Path) -> bool:
    return p.is_dir() and (p / INFO).is_file()


def episode_path(root: Path, index: int) -> Path:
    return root / f"episode_{index:06d}"


def parse_episode_path(p: Path) -> tuple[Path, int] | None:
    """(dataset root, episode index) for a virtual episode path, else None."""
    m = EPISODE_RE.match(p.name)
    if m is None or not (p.parent / INFO).is_file():
        return None
    return p.parent, int(m.group(1))


def _pq() -> Any:
    try:
        import pyarrow.parquet as pq
    except ImportError:
        raise EpisodeError(
            "reading LeRobot datasets needs pyarrow; install it with `pip install bpp[formats]`"
        ) from None
    return pq


def load_info(root: Path) -> dict[str, Any]:
    try:
        info = json.loads((root / INFO).read_text())
    except (OSError, ValueError) as e:
        raise EpisodeError(f"{root / INFO}: unreadable ({e}); copy the dataset again") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise EpisodeError(f"{root / INFO}: no 'features'; not a LeRobot dataset")
    version = str(info.get("codebase_version", ""))
    if version not in SUPPORTED_VERSIONS:
        raise EpisodeError(
            f"{root / INFO}: codebase_version {version!r} is not supported (supported: "
            f"{', '.join(SUPPORTED_VERSIONS)}); convert it with LeRobot's converters"
        )
    return info


def video_keys(info: dict[str, Any]) -> list[str]:
    return sorted(k for k, f in info["features"].items() if f.get("dtype") == "video")


@functools.lru_cache(maxsize=8)
def _episodes_table(root: Path, version: str, stamp: int) -> tuple[dict[str, Any], ...]:
    """All per-episode metadata rows (dicts), cached per dataset and `meta/` change time."""
    if version.startswith("v2"):
        path = root / "meta" / "episodes.jsonl"
        try:
            lines = path.read_text().splitlines()
            return tuple(json.loads(line) for line in lines if line.strip())
        except (OSError, ValueError) as e:
            if (hint := placeholder(path)) is not None:
                raise hint from None
            raise EpisodeError(f"{path}: unreadable ({e}); copy the dataset again") from None
    files = sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise EpisodeError(f"{root}/meta/episodes: no episode tables; copy the dataset again")
    pq = _pq()
    rows: list[dict[str, Any]] = []
    for f in files:
        try:
            cols = [c for c in pq.read_schema(f).names if not c.startswith("stats/")]
            rows.extend(pq.read_table(f, columns=cols).to_pylist())
        except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ...
            if (hint := placeholder(f)) is not None:
                raise hint from None
            raise EpisodeError(
                f"{f}: unreadable parquet ({type(e).__name__}); copy the dataset again"
            ) from None
    return tuple(rows)


def episodes_meta(root: Path) -> dict[int, dict[str, Any]]:
    """Episode index -> its metadata row (episodes.jsonl line or meta/episodes row)."""
    info = load_info(root)
    stamp = (root / "meta").stat().st_mtime_ns + (root / INFO).stat().st_mtime_ns
    rows = _episodes_table(root, str(info["codebase_version"]), stamp)
    out = {}
    for r in rows:
        try:
            out[int(r["episode_index"])] = r
        except (KeyError, TypeError, ValueError):
            raise EpisodeError(f"{root}/meta: an episode row has no episode_index") from None
    return out


def episode_indices(root: Path) -> list[int]:
    return sorted(episodes_meta(root))


def layout(root: Path, index: int) -> EpisodeLayout:
    """Files of episode `index` of the dataset at `root`. Raises `EpisodeError`."""
    info = load_info(root)
    version = str(info["codebase_version"])
    meta = episodes_meta(root).get(index)
    if meta is None:
        raise EpisodeError(
            f"{episode_path(root, index)}: no episode {index} in {root}/meta; "
            "list the dataset folder to see its episodes"
        )
    chunks_size = int(info.get("chunks_size", 1000)) or 1000
    videos: dict[str, VideoSpan] = {}
    try:
        if version.startswith("v2"):
            chunk = index // chunks_size
            data = str(info.get("data_path") or V2_DATA).format(
                episode_chunk=chunk, episode_index=index
            )
            for key in video_keys(info):
                rel = str(info.get("video_path") or V2_VIDEO).format(
                    episode_chunk=chunk, video_key=key, episode_index=index
                )
                videos[key] = VideoSpan(root / rel, 0.0, None)
            shared = False
        else:
            data = str(info.get("data_path") or V3_DATA).format(
                chunk_index=int(meta["data/chunk_index"]), file_index=int(meta["data/file_index"])
            )
            for key in video_keys(info):
                rel = str(info.get("video_path") or V3_VIDEO).format(
                    video_key=key,
                    chunk_index=int(meta[f"videos/{key}/chunk_index"]),
                    file_index=int(meta[f"videos/{key}/file_index"]),
                )
                videos[key] = VideoSpan(
                    root / rel,
                    float(meta[f"videos/{key}/from_timestamp"]),
                    float(meta[f"videos/{key}/to_timestamp"]),
                )
            shared = True
    except (KeyError, ValueError, TypeError, IndexError) as e:
        raise EpisodeError(
            f"{episode_path(root, index)}: episode metadata lacks {e}; the dataset's meta/ "
            "does not match its codebase_version"
        ) from None
    tasks = meta.get("tasks") or []
    return EpisodeLayout(
        root=root,
        version=version,
        index=index,
        fps=float(info.get("fps", 30)),
        features=dict(info["features"]),
        data_path=root / data,
        shared_data=shared,
        videos=videos,
        tasks=tuple(str(t) for t in (tasks if isinstance(tasks, list) else [tasks])),
        robot_type=str(info.get("robot_type") or ""),
    )


def read_rows(lay: EpisodeLayout, columns: list[str] | None = None) -> Any:
    """The episode's rows as a pyarrow Table, in frame order."""
    pq = _pq()
    if not lay.data_path.is_file():
        raise EpisodeError(f"{lay.data_path}: missing; copy the dataset again")
    try:
        if lay.shared_data:
            table = pq.read_table(
                lay.data_path, columns=columns, filters=[("episode_index", "=", lay.index)]
            )
        else:
            table = pq.read_table(lay.data_path, columns=columns)
    except Exception as e:  # pyarrow raises ArrowInvalid, OSError, ...
        if (hint := placeholder(lay.data_path)) is not None:
            raise hint from None
        raise EpisodeError(
            f"{lay.data_path}: unreadable parquet ({type(e).__name__}); copy the dataset again"
        ) from None
    if "frame_index" in table.column_names:
        table = table.sort_by("frame_index")
    return table
