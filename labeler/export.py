"""Keyframes written back into the formats other tools read: LeRobot dataset copies and MCAP.

- LeRobot (`export_lerobot`): a copy of the dataset where every file is a new file (a
  copy-on-write clone where the filesystem has them, else a byte copy; never a hard link, so
  editing the copy leaves the source as it was). Each data parquet file gains a per-frame
  boolean column `bpp_keyframe_<task>` (True on the row of each keyframe: the newest row at
  or before its time, i.e. the sidecar's step), declared in `meta/info.json` features, plus
  an events table `meta/bpp_keyframes_<task>.parquet` (one row per keyframe: episode_index,
  frame_index, timestamp s, t_ns, source, review status). LeRobot readers load the column
  like any other feature. The copy leaves out the project's own files (sidecars, their
  backups, lock files: `NOT_EXPORTED`). When the dataset has `meta/stats.json`, the column
  gets its entry there (the statistics the other features have: min, max, mean, std, count,
  quantiles).
  A dataset that declares LeRobot's language columns (v3.0 annotated with
  `lerobot-annotate`: `language_events`, dtype "language") also gets each keyframe as a row
  of `language_events` on its frame, in LeRobot's row schema (role, content, style, camera,
  tool_calls; style `bpp_keyframe`).
- MCAP (`export_mcap`): a copy of the episode as ROS 2 MCAP with a `/bpp/keyframes` channel
  (std_msgs/msg/String, one JSON message per keyframe at its time: task, t_ns, step, source),
  a `/bpp/keyframes/events` channel of `foxglove.Event` (JSON; start = end = the keyframe's
  time; metadata task, source, review_status, revision, index, step, t_ns) that Foxglove
  shows on its timeline, and a metadata record `bpp.keyframes` (the sidecar summary).
  `.mcap` sources are copied record by record (schemas, channels, messages, metadata,
  attachments as they are); other formats (bags, ALOHA, LeRobot episodes) are re-serialized
  from their readers' messages. LeRobot video cameras stay compressed: their MP4 packets
  become `foxglove.CompressedVideo` messages (see `labeler.video_packets`), or JPEG
  CompressedImage where Foxglove cannot play the codec.

Outputs appear only when complete (temp name, then rename); a failed write (disk full,
read-only destination) is one `ExportError` line and leaves nothing behind: the temp file
and the folders the export created are removed.
"""

from __future__ import annotations

import contextlib
import errno
import fnmatch
import json
import os
import re
import shutil
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from data_schemas import messages as M
from data_schemas.readers import lerobot_meta as lrmeta
from data_schemas.readers import open_episode
from data_schemas.readers.lerobot_keyframes import column_name, labeled_metadata
from data_schemas.sidecar import Sidecar
from labeler import foxglove as fg
from labeler.errors import ExportError

KEYFRAME_TOPIC = "/bpp/keyframes"
#: `foxglove.Event` per keyframe (start = end = its time), shown on Foxglove's timeline.
EVENT_TOPIC = "/bpp/keyframes/events"
KEYFRAME_METADATA = "bpp.keyframes"


#: LeRobot's per-frame event annotation column (`lerobot.datasets.language`, declared in
#: `meta/info.json` features with dtype "language") and the style of the rows written there.
#: LeRobot's recipes bind rows by style; register it to use it (`EXTENDED_STYLES` and
#: `EVENT_ONLY_STYLES` in `lerobot.datasets.language`).
LANGUAGE_EVENTS = "language_events"
KEYFRAME_STYLE = "bpp_keyframe"


@dataclass(frozen=True)
class LabeledEpisode:
    """An episode and its sidecar (None when it has none or a stale one: exported unmarked)."""

    path: Path
    sidecar: Sidecar | None


def summary(sc: Sidecar) -> dict[str, str]:
    """The `bpp.keyframes` metadata record of a sidecar (all values strings)."""
    return {
        "schema": sc.schema,
        "task": sc.task.name,
        "episode_sha256": sc.episode.sha256,
        "detector": f"{sc.detector.backend}:{sc.detector.model}",
        "rate_hz": repr(sc.detector.rate_hz),
        "cameras": json.dumps(list(sc.detector.cameras)),
        "complete": "true" if sc.complete else "false",
        "review_status": sc.review.status,
        "review_revision": str(sc.review.revision),
        "n_keyframes": str(len(sc.keyframes)),
        "keyframes_t_ns": json.dumps([k.t_ns for k in sc.keyframes]),
        "keyframes_step": json.dumps([k.step for k in sc.keyframes]),
    }


def keyframe_message(sc: Sidecar, i: int) -> str:
    k = sc.keyframes[i]
    return json.dumps(
        {"task": sc.task.name, "index": i, "t_ns": k.t_ns, "step": k.step, "source": k.source}
    )


# ---------------------------------------------------------------- files


#: Linux FICLONE ioctl: share the source's blocks copy-on-write (btrfs, XFS, bcachefs).
_FICLONE = 0x40049409


def _clone_or_copy(src: str, dst: str) -> object:
    """Copy `src` to `dst` as a new file: a copy-on-write clone where the filesystem has one,
    else a byte copy. Never a hard link, so writing the copy cannot change the source."""
    try:
        import fcntl

        with open(src, "rb") as fi, open(dst, "wb") as fo:
            fcntl.ioctl(fo.fileno(), _FICLONE, fi.fileno())
        shutil.copystat(src, dst)
    except (OSError, ImportError):
        shutil.copy2(src, dst)
    return dst


def _new_folders(folder: Path) -> list[Path]:
    """The folders `folder.mkdir(parents=True)` would create, deepest first."""
    out: list[Path] = []
    while not folder.exists() and folder != folder.parent:
        out.append(folder)
        folder = folder.parent
    return out


def _undo(tmp: Path, folders: Sequence[Path]) -> None:
    """Remove a failed export's temp file (or tree) and the empty folders it created."""
    if tmp.is_dir() and not tmp.is_symlink():
        shutil.rmtree(tmp, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
    for d in folders:
        with contextlib.suppress(OSError):
            d.rmdir()


def write_error(out: Path, e: OSError, source: Path | None = None) -> ExportError:
    """One line for an OS error met while exporting to `out` (the source `source` could not
    be read when the error names it), with the fix where there is one."""
    what, code = e.strerror or type(e).__name__, e.errno
    if isinstance(e, shutil.Error) and e.args and isinstance(e.args[0], list) and e.args[0]:
        why = str(e.args[0][0][-1])  # copytree collects (src, dst, why) per failed file
        m = re.match(r"\[Errno (\d+)\] ([^:]*)", why)
        what, code = (m.group(2), int(m.group(1))) if m else (why[:200], None)
    named = Path(os.fsdecode(e.filename)) if e.filename is not None else None
    if source is not None and named is not None and named.is_relative_to(source):
        return ExportError(f"{source}: cannot read it ({what}); {out} was not written")
    hint = {
        errno.ENOSPC: "; the disk is full: free space or pick another --dest",
        errno.EDQUOT: "; over the disk quota: free space or pick another --dest",
        errno.EROFS: "; read-only file system: pick another --dest",
        errno.EACCES: "; check the permissions or pick another --dest",
        errno.EPERM: "; check the permissions or pick another --dest",
    }.get(code or 0, "")
    return ExportError(f"{out}: not exported ({what}); nothing was left behind{hint}")


def _replace(path: Path, data: bytes) -> None:
    """Write `data` at `path` through a new inode (temp file, then rename)."""
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ---------------------------------------------------------------- LeRobot

#: Files of this project's own that live in a labeled dataset and never go into its copy
#: (a Hub push of the export would publish them): sidecars (the keyframes are in the column
#: now), their review backups and temp files, and the sidecar and lease lock files.
NOT_EXPORTED = (
    "*.keyframes.json",
    "*.keyframes.json.*.bak",
    ".*.keyframes.json.*.tmp",
    ".bpp-*.lock",
)


def not_exported(_folder: str, names: list[str]) -> set[str]:
    """The `names` (of one folder) that the export leaves out (`NOT_EXPORTED`), as
    `shutil.copytree`'s `ignore` wants them."""
    return {n for n in names if any(fnmatch.fnmatchcase(n, pat) for pat in NOT_EXPORTED)}


def export_lerobot(
    root: Path, task: str, episodes: Sequence[LabeledEpisode], dest: Path
) -> tuple[Path, int]:
    """Copy the dataset at `root` to `dest/<root name>` with the keyframe column and events
    table. Returns (the copy, keyframes written). Raises `ExportError`/`BppError`."""
    info = lrmeta.load_info(root)
    out = dest / root.name
    if out.exists():
        raise ExportError(f"{out}: already exists; remove it or pick another --dest")
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise ExportError(f"{out}: inside the dataset {root}; pick a --dest outside it")
    col = column_name(task)
    events = _keyframe_events(root, episodes)
    # (episode_index, frame_index) of every keyframe row
    marked = {(e["episode_index"], e["frame_index"]) for e in events}
    folders = _new_folders(out.parent)
    tmp = out.with_name(f".{out.name}.part")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        if tmp.exists():
            shutil.rmtree(tmp)
        shutil.copytree(root, tmp, copy_function=_clone_or_copy, ignore=not_exported)
        for f in sorted((tmp / "data").rglob("*.parquet")):
            _mark_rows(f, col, marked, events if _declares_language(info) else None, task)
        _write_meta(tmp, info, col, len(marked), events, _labeled(episodes))
        os.replace(tmp, out)
    except BaseException as e:
        _undo(tmp, folders)
        if isinstance(e, OSError):  # shutil.Error (a failed copytree) is one too
            raise write_error(out, e, root) from None
        raise
    return out, len(events)


def _keyframe_events(root: Path, episodes: Sequence[LabeledEpisode]) -> list[dict[str, Any]]:
    """One row of the events table per keyframe of `episodes` (episodes of the dataset at
    `root`): episode and frame index, timestamp (s), `t_ns` (ns), source, review status."""
    events: list[dict[str, Any]] = []
    for item in episodes:
        if item.sidecar is None:
            continue
        parsed = lrmeta.parse_episode_path(item.path)
        if parsed is None or parsed[0].resolve() != root.resolve():
            raise ExportError(f"{item.path}: not an episode of {root}")
        lay = lrmeta.layout(root, parsed[1])
        rows = lrmeta.read_rows(lay, ["frame_index", "timestamp", "episode_index"])
        with open_episode(item.path) as ep:
            steps = ep.step_times()
            frame_index = rows.column("frame_index").to_numpy()
            ts = rows.column("timestamp").to_numpy()
            for k in item.sidecar.keyframes:
                i = ep.step_at(k.t_ns)
                if i >= len(frame_index) or len(steps) != len(frame_index):
                    raise ExportError(f"{item.path}: step {i} has no row; relabel the episode")
                events.append(
                    {
                        "episode_index": lay.index,
                        "frame_index": int(frame_index[i]),
                        "timestamp": float(ts[i]),
                        "t_ns": int(k.t_ns),
                        "source": k.source,
                        "review_status": item.sidecar.review.status,
                    }
                )
    return events


def _mark_rows(
    f: Path,
    col: str,
    marked: set[tuple[int, int]],
    language_events: list[dict[str, Any]] | None,
    task: str,
) -> None:
    """Rewrite the data file `f` with the bool column `col` (True on the `marked` rows) and,
    when the dataset declares language events, the keyframes in its `language_events`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pq.read_table(f)
    if col in table.column_names:
        table = table.drop_columns([col])
    ep_idx = table.column("episode_index").to_numpy()
    fr_idx = table.column("frame_index").to_numpy()
    flags = np.fromiter(
        ((int(e), int(i)) in marked for e, i in zip(ep_idx, fr_idx, strict=True)),
        dtype=bool,
        count=len(ep_idx),
    )
    table = table.append_column(col, pa.array(flags, pa.bool_()))
    if LANGUAGE_EVENTS in table.column_names and language_events is not None:
        table = _with_language_events(table, task, language_events, pa)
    table = table.replace_schema_metadata(_hf_metadata(table.schema.metadata, col))
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    _replace(f, sink.getvalue().to_pybytes())


def _labeled(episodes: Sequence[LabeledEpisode]) -> list[int]:
    """The indices of the LeRobot `episodes` that have a sidecar."""
    parsed = [lrmeta.parse_episode_path(e.path) for e in episodes if e.sidecar is not None]
    return [p[1] for p in parsed if p is not None]


def _write_meta(
    tmp: Path,
    info: dict[str, Any],
    col: str,
    n_marked: int,
    events: list[dict[str, Any]],
    labeled: list[int],
) -> None:
    """The copy's metadata: `col` in info.json's features and stats.json (when there is
    one), and the events table `meta/bpp_keyframes_<task>.parquet` (its schema metadata
    names the `labeled` episodes: `lerobot_keyframes.LABELED_KEY`)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info["features"][col] = {"dtype": "bool", "shape": [1], "names": None}
    _replace(tmp / lrmeta.INFO, json.dumps(info, indent=4).encode())
    stats_path = tmp / "meta" / "stats.json"
    if stats_path.is_file():
        stats = json.loads(stats_path.read_text())
        n_rows = sum(pq.read_metadata(f).num_rows for f in (tmp / "data").rglob("*.parquet"))
        stats[col] = column_stats(n_rows, n_marked, _stat_keys(stats))
        _replace(stats_path, json.dumps(stats, indent=4).encode())
    ev = pa.Table.from_pylist(events, schema=_events_schema(pa))
    ev = ev.replace_schema_metadata(labeled_metadata(labeled))
    sink = pa.BufferOutputStream()
    pq.write_table(ev, sink)
    _replace(
        tmp / "meta" / f"{col.replace('bpp_keyframe_', 'bpp_keyframes_')}.parquet",
        sink.getvalue().to_pybytes(),
    )


def _events_schema(pa: Any) -> Any:
    """The events table's columns (pyarrow passed in: imported only when exporting)."""
    return pa.schema(
        [
            ("episode_index", pa.int64()),
            ("frame_index", pa.int64()),
            ("timestamp", pa.float64()),
            ("t_ns", pa.int64()),
            ("source", pa.string()),
            ("review_status", pa.string()),
        ]
    )


def _declares_language(info: dict[str, Any]) -> bool:
    feat = info.get("features", {}).get(LANGUAGE_EVENTS)
    return isinstance(feat, dict) and feat.get("dtype") == "language"


def keyframe_language_row(task: str, source: str, review_status: str) -> dict[str, Any]:
    """A keyframe as a row of LeRobot's `language_events` column (role, content, style,
    camera, tool_calls), style `KEYFRAME_STYLE`."""
    return {
        "role": "assistant",
        "content": f"keyframe: {task} ({source}, {review_status})",
        "style": KEYFRAME_STYLE,
        "camera": None,
        "tool_calls": None,
    }


def _with_language_events(table: Any, task: str, events: Sequence[dict[str, Any]], pa: Any) -> Any:
    """`table` with each keyframe's row appended to `language_events` on its frame; rows
    this export wrote for the same task before are replaced, other rows kept as they are."""
    at: dict[tuple[int, int], list[dict[str, Any]]] = {}
    for e in events:
        row = keyframe_language_row(task, e["source"], e["review_status"])
        at.setdefault((e["episode_index"], e["frame_index"]), []).append(row)
    mine = f"keyframe: {task} ("
    column = table.column(LANGUAGE_EVENTS)
    cells = column.to_pylist()
    eps = table.column("episode_index").to_pylist()
    frames = table.column("frame_index").to_pylist()
    new = []
    for cell, e, i in zip(cells, eps, frames, strict=True):
        kept = [
            r
            for r in cell or []
            if not (r.get("style") == KEYFRAME_STYLE and str(r.get("content", "")).startswith(mine))
        ]
        new.append(kept + at.get((int(e), int(i)), []))
    index = table.column_names.index(LANGUAGE_EVENTS)
    # Built with extension types (JSON tool calls) as their storage, then cast back.
    values = pa.array(new, type=_storage_type(column.type, pa)).cast(column.type)
    return table.set_column(index, LANGUAGE_EVENTS, values)


def _storage_type(t: Any, pa: Any) -> Any:
    """`t` with every extension type (e.g. `pa.json_()`) replaced by its storage type."""
    if isinstance(t, pa.BaseExtensionType):
        return _storage_type(t.storage_type, pa)
    if pa.types.is_list(t):
        return pa.list_(t.value_field.with_type(_storage_type(t.value_type, pa)))
    if pa.types.is_struct(t):
        return pa.struct([f.with_type(_storage_type(f.type, pa)) for f in t])
    return t


def _stat_keys(stats: dict[str, Any]) -> list[str]:
    """The statistic names the dataset's other features carry (LeRobot's: min, max, mean,
    std, count; v3 adds q01 ... q99)."""
    keys: dict[str, None] = {}
    for entry in stats.values():
        if isinstance(entry, dict):
            keys.update(dict.fromkeys(entry))
    return list(keys) or ["min", "max", "mean", "std", "count"]


def column_stats(n_rows: int, n_true: int, keys: Sequence[str]) -> dict[str, list[float | int]]:
    """Statistics of a boolean column with `n_true` of `n_rows` rows set, as LeRobot stores
    them (each a list over the feature's one dimension; quantile `qNN` of a 0/1 variable)."""
    p = n_true / n_rows if n_rows else 0.0
    out: dict[str, list[float | int]] = {}
    for k in keys:
        if k == "min":
            out[k] = [float(n_true == n_rows and n_rows > 0)]
        elif k == "max":
            out[k] = [float(n_true > 0)]
        elif k == "mean":
            out[k] = [p]
        elif k == "std":
            out[k] = [float(np.sqrt(p * (1 - p)))]
        elif k == "count":
            out[k] = [n_rows]
        elif re.fullmatch(r"q\d\d", k):
            out[k] = [float(int(k[1:]) / 100 > 1 - p)]
    return out


def _hf_metadata(meta: dict[bytes, bytes] | None, col: str) -> dict[bytes, bytes] | None:
    """The parquet schema metadata with the new column declared in the `huggingface` features
    (the `datasets` library checks columns against it), other keys kept."""
    if not meta:
        return meta
    meta = dict(meta)
    raw = meta.get(b"huggingface")
    if raw is not None:
        with contextlib.suppress(ValueError, TypeError, AttributeError):
            hf = json.loads(raw)
            hf.setdefault("info", {}).setdefault("features", {})[col] = {
                "dtype": "bool",
                "_type": "Value",
            }
            meta[b"huggingface"] = json.dumps(hf).encode()
    return meta


# ---------------------------------------------------------------- MCAP


def event_metadata(sc: Sidecar, i: int) -> dict[str, str]:
    """The key/value metadata of keyframe `i`'s `foxglove.Event`."""
    k = sc.keyframes[i]
    return {
        "task": sc.task.name,
        "source": k.source,
        "review_status": sc.review.status,
        "revision": str(sc.review.revision),
        "index": str(i),
        "step": str(k.step),
        "t_ns": str(k.t_ns),
    }


class _McapOut:
    """An MCAP writer that dedupes schemas and channels by content (a thin layer on mcap's)."""

    def __init__(self, f: Any, profile: str, library: str) -> None:
        from mcap.writer import CompressionType, Writer

        self.w = Writer(f, chunk_size=1 << 20, compression=CompressionType.NONE)
        self.w.start(profile=profile, library=library)
        self._schemas: dict[tuple[str, str, bytes], int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[int, int] = {}

    def schema(self, name: str, encoding: str, data: bytes) -> int:
        key = (name, encoding, data)
        if key not in self._schemas:
            self._schemas[key] = self.w.register_schema(name, encoding, data)
        return self._schemas[key]

    def channel(
        self, topic: str, encoding: str, schema_id: int, metadata: dict[str, str] | None = None
    ) -> int:
        if topic not in self._channels:
            self._channels[topic] = self.w.register_channel(
                topic, encoding, schema_id, metadata or {}
            )
        return self._channels[topic]

    def add(self, cid: int, t_ns: int, data: bytes, publish_ns: int | None = None) -> None:
        seq = self._seq.get(cid, 0)
        self._seq[cid] = seq + 1
        publish = t_ns if publish_ns is None else publish_ns
        self.w.add_message(cid, log_time=t_ns, data=data, publish_time=publish, sequence=seq)

    def cdr(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        if topic not in self._channels:
            text, _ = M.TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            self.channel(topic, "cdr", self.schema(msgtype, "ros2msg", text.encode()))
        self.add(self._channels[topic], t_ns, bytes(M.TYPESTORE.serialize_cdr(msg, msgtype)))

    def json(self, topic: str, schema: dict[str, Any], t_ns: int, data: bytes) -> None:
        if topic not in self._channels:
            sid = self.schema(schema["title"], fg.SCHEMA_ENCODING, fg.schema_bytes(schema))
            self.channel(topic, fg.MESSAGE_ENCODING, sid)
        self.add(self._channels[topic], t_ns, data)

    def keyframes(self, sc: Sidecar) -> None:
        """The `/bpp/keyframes` String channel and the `foxglove.Event` channel."""
        for i, k in enumerate(sc.keyframes):
            self.cdr(KEYFRAME_TOPIC, M.STRING, k.t_ns, M.string(keyframe_message(sc, i)))
        for i, k in enumerate(sc.keyframes):
            self.json(
                EVENT_TOPIC,
                fg.EVENT_SCHEMA,
                k.t_ns,
                fg.event(k.t_ns, k.t_ns, event_metadata(sc, i)),
            )
        self.w.add_metadata(KEYFRAME_METADATA, summary(sc))


def export_mcap(episode: Path, sc: Sidecar, out: Path) -> Path:
    """Write `episode` as MCAP at `out` with the `/bpp/keyframes` channel, the
    `/bpp/keyframes/events` `foxglove.Event` channel and the `bpp.keyframes` metadata."""
    if out.exists():
        raise ExportError(f"{out}: already exists; remove it or pick another --dest")
    folders = _new_folders(out.parent)
    tmp = out.with_name(f".{out.name}.part")
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as o:
            if episode.is_file() and episode.suffix == ".mcap":
                _copy_mcap(episode, sc, o)
            else:
                _convert(episode, sc, o)
            o.flush()
            os.fsync(o.fileno())
        os.replace(tmp, out)
    except BaseException as e:
        _undo(tmp, folders)
        if isinstance(e, OSError):
            raise write_error(out, e, episode) from None
        raise
    return out


def _copy_mcap(src: Path, sc: Sidecar, o: Any) -> None:
    from mcap.reader import make_reader

    ours = (KEYFRAME_TOPIC, EVENT_TOPIC)  # a re-export replaces them
    with open(src, "rb") as f:
        reader = make_reader(f)
        header = reader.get_header()
        w = _McapOut(o, header.profile or "ros2", header.library or "bpp")
        channel_ids: dict[int, int] = {}
        for schema, channel, msg in reader.iter_messages(log_time_order=True):
            if channel.topic in ours:
                continue
            if channel.id not in channel_ids:
                sid = 0 if schema is None else w.schema(schema.name, schema.encoding, schema.data)
                channel_ids[channel.id] = w.channel(
                    channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                )
            w.w.add_message(
                channel_ids[channel.id],
                log_time=msg.log_time,
                data=msg.data,
                publish_time=msg.publish_time,
                sequence=msg.sequence,
            )
        f.seek(0)
        for m in make_reader(f).iter_metadata():
            if m.name != KEYFRAME_METADATA:
                w.w.add_metadata(m.name, dict(m.metadata))
        f.seek(0)
        for a in make_reader(f).iter_attachments():
            w.w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        w.keyframes(sc)
        w.w.finish()


def _video_streams(ep: Any) -> dict[str, list[tuple[int, bytes]]]:
    """For a LeRobot episode: each video camera topic's frames as (log time ns, JSON
    `foxglove.CompressedVideo` message), packets copied from the MP4 and logged at the row
    they show. Cameras Foxglove cannot play are left out (written as JPEG by the caller)."""
    from data_schemas.readers.lerobot import LeRobotReader, camera_topic
    from labeler.video_packets import span_packets

    reader = ep.reader
    if not isinstance(reader, LeRobotReader):
        return {}
    lay = reader.layout()
    tol = 0.5 / lay.fps
    out: dict[str, list[tuple[int, bytes]]] = {}
    for key, span in sorted(lay.videos.items()):
        topic = camera_topic(key)
        if topic not in ep.topics:
            continue
        got = span_packets(span.path, span.from_s, span.to_s, tol)
        if got is None:
            continue
        fmt, packets = got
        times = ep.topics[topic].times_ns
        rows = [int(t) for t in times]
        frames: list[tuple[int, bytes]] = []
        for p in packets:
            rel_ns = (p.t_s - span.from_s) * 1e9
            j = int(np.clip(np.searchsorted(times, rel_ns - tol * 1e9), 0, len(rows) - 1))
            frames.append((rows[j], fg.compressed_video(rows[j], topic.strip("/"), p.data, fmt)))
        out[topic] = frames
    return out


def _convert(src: Path, sc: Sidecar, o: Any) -> None:
    from data_schemas.images import encode_jpeg

    with open_episode(src) as ep:
        w = _McapOut(o, "ros2", "bpp")
        video = _video_streams(ep)
        # Messages go in log-time order across topics, as a recorder would have written them.
        streams: list[tuple[int, str, str, int]] = []
        for topic in sorted(ep.topics):
            info = ep.topics[topic]
            if topic in video:
                streams.extend((t, topic, "", i) for i, (t, _) in enumerate(video[topic]))
            elif info.count:
                streams.extend((int(t), topic, info.msgtype, 0) for t in info.times_ns)
        streams.sort()
        by_topic: dict[str, dict[int, Any]] = {}
        for t, topic, msgtype, i in streams:
            if topic in video:
                w.json(topic, fg.COMPRESSED_VIDEO_SCHEMA, t, video[topic][i][1])
                continue
            if topic not in by_topic or t not in by_topic[topic]:
                times = ep.topics[topic].times_ns
                j = int(np.searchsorted(times, t))
                by_topic[topic] = ep.reader.fetch(topic, [int(x) for x in times[j : j + 64]])
            msg = by_topic[topic][t]
            if msgtype == M.IMAGE and ep.index.format == "lerobot":
                # Decoded video Foxglove cannot play: JPEG, not raw pixels (~100x smaller).
                msgtype, msg = M.COMPRESSED_IMAGE, _jpeg(t, msg, encode_jpeg)
            try:
                w.cdr(topic, msgtype, t, msg)
            except (KeyError, TypeError, AttributeError, ValueError) as e:
                raise ExportError(
                    f"{src}: {topic} ({msgtype}) cannot be written as ROS 2 CDR "
                    f"({type(e).__name__}); export only MCAP sources or convert this topic"
                ) from None
        for name, rec in ep.index.metadata.items():
            if name != KEYFRAME_METADATA:
                w.w.add_metadata(name, {k: str(v) for k, v in rec.items()})
        w.keyframes(sc)
        w.w.finish()


def _jpeg(t_ns: int, msg: Any, encode: Any) -> Any:
    rgb = np.asarray(msg.data, dtype=np.uint8).reshape(int(msg.height), int(msg.width), 3)
    return M.compressed_image(t_ns, encode(rgb), "jpeg")
