"""Keyframes written back into the formats other tools read: LeRobot dataset copies and MCAP.

- LeRobot (`export_lerobot`): a copy of the dataset (videos and untouched files hard-linked
  when the filesystem allows, else copied; nothing in the source is ever written) where each
  data parquet file gains a per-frame boolean column `bpp_keyframe_<task>` (True on the row
  of each keyframe: the newest row at or before its time, i.e. the sidecar's step), declared
  in `meta/info.json` features, plus an events table `meta/bpp_keyframes_<task>.parquet`
  (one row per keyframe: episode_index, frame_index, timestamp s, t_ns, source, review
  status). LeRobot readers load the column like any other feature.
- MCAP (`export_mcap`): a copy of the episode as ROS 2 MCAP with a `/bpp/keyframes` channel
  (std_msgs/msg/String, one JSON message per keyframe at its time: task, t_ns, step, source)
  and a metadata record `bpp.keyframes` (the sidecar summary). `.mcap` sources are copied
  record by record (schemas, channels, messages, metadata, attachments as they are); other
  formats (bags, ALOHA, LeRobot episodes) are re-serialized from their readers' messages.

Outputs appear only when complete (temp name, then rename).
"""

from __future__ import annotations

import contextlib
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
from data_schemas.errors import BppError
from data_schemas.readers import lerobot_meta as lrmeta
from data_schemas.readers import open_episode
from data_schemas.sidecar import Sidecar
from data_schemas.writer import McapEpisodeWriter

KEYFRAME_TOPIC = "/bpp/keyframes"
KEYFRAME_METADATA = "bpp.keyframes"


class ExportError(BppError):
    """An export cannot be written (destination exists, unsupported input, ...)."""


@dataclass(frozen=True)
class LabeledEpisode:
    """An episode and its sidecar (None when it has none or a stale one: exported unmarked)."""

    path: Path
    sidecar: Sidecar | None


def column_name(task: str) -> str:
    """`bpp_keyframe_<task>`, the task name reduced to [a-z0-9_]."""
    return "bpp_keyframe_" + re.sub(r"[^a-z0-9_]", "_", task.lower())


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


def _link_or_copy(src: str, dst: str) -> object:
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)
    return dst


def _replace(path: Path, data: bytes) -> None:
    """Write `data` at `path` through a new inode (the old one may be a link to the source)."""
    tmp = path.with_name(f".{path.name}.part")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# ---------------------------------------------------------------- LeRobot


def export_lerobot(
    root: Path, task: str, episodes: Sequence[LabeledEpisode], dest: Path
) -> tuple[Path, int]:
    """Copy the dataset at `root` to `dest/<root name>` with the keyframe column and events
    table. Returns (the copy, keyframes written). Raises `ExportError`/`BppError`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    info = lrmeta.load_info(root)
    out = dest / root.name
    if out.exists():
        raise ExportError(f"{out}: already exists; remove it or pick another --dest")
    if out.resolve() == root.resolve() or root.resolve() in out.resolve().parents:
        raise ExportError(f"{out}: inside the dataset {root}; pick a --dest outside it")
    col = column_name(task)
    # (episode_index, frame_index) of every keyframe row, and the events table rows.
    marked: set[tuple[int, int]] = set()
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
                marked.add((lay.index, int(frame_index[i])))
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
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.part")
    if tmp.exists():
        shutil.rmtree(tmp)
    shutil.copytree(root, tmp, copy_function=_link_or_copy)
    try:
        for f in sorted((tmp / "data").rglob("*.parquet")):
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
            table = table.replace_schema_metadata(_hf_metadata(table.schema.metadata, col))
            sink = pa.BufferOutputStream()
            pq.write_table(table, sink)
            _replace(f, sink.getvalue().to_pybytes())
        info["features"][col] = {"dtype": "bool", "shape": [1], "names": None}
        _replace(tmp / lrmeta.INFO, json.dumps(info, indent=4).encode())
        ev = pa.Table.from_pylist(
            events,
            schema=pa.schema(
                [
                    ("episode_index", pa.int64()),
                    ("frame_index", pa.int64()),
                    ("timestamp", pa.float64()),
                    ("t_ns", pa.int64()),
                    ("source", pa.string()),
                    ("review_status", pa.string()),
                ]
            ),
        )
        sink = pa.BufferOutputStream()
        pq.write_table(ev, sink)
        _replace(
            tmp / "meta" / f"{col.replace('bpp_keyframe_', 'bpp_keyframes_')}.parquet",
            sink.getvalue().to_pybytes(),
        )
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out, len(events)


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


def export_mcap(episode: Path, sc: Sidecar, out: Path) -> Path:
    """Write `episode` as MCAP at `out` with the `/bpp/keyframes` channel and metadata."""
    if out.exists():
        raise ExportError(f"{out}: already exists; remove it or pick another --dest")
    if episode.is_file() and episode.suffix == ".mcap":
        _copy_mcap(episode, sc, out)
    else:
        _convert(episode, sc, out)
    return out


def _string_cdr(text: str) -> bytes:
    return bytes(M.TYPESTORE.serialize_cdr(M.string(text), M.STRING))


def _copy_mcap(src: Path, sc: Sidecar, out: Path) -> None:
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer

    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.part")
    try:
        with open(src, "rb") as f, open(tmp, "wb") as o:
            reader = make_reader(f)
            w = Writer(o, chunk_size=1 << 20, compression=CompressionType.NONE)
            header = reader.get_header()
            w.start(profile=header.profile or "ros2", library=header.library or "bpp")
            schema_ids: dict[int, int] = {}
            channel_ids: dict[int, int] = {}
            for schema, channel, msg in reader.iter_messages(log_time_order=True):
                if channel.id not in channel_ids:
                    sid = 0
                    if schema is not None:
                        if schema.id not in schema_ids:
                            schema_ids[schema.id] = w.register_schema(
                                schema.name, schema.encoding, schema.data
                            )
                        sid = schema_ids[schema.id]
                    channel_ids[channel.id] = w.register_channel(
                        channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                    )
                w.add_message(
                    channel_ids[channel.id],
                    log_time=msg.log_time,
                    data=msg.data,
                    publish_time=msg.publish_time,
                    sequence=msg.sequence,
                )
            text, _ = M.TYPESTORE.generate_msgdef(M.STRING, ros_version=2)
            kid = w.register_channel(
                KEYFRAME_TOPIC, "cdr", w.register_schema(M.STRING, "ros2msg", text.encode())
            )
            for i, k in enumerate(sc.keyframes):
                data = _string_cdr(keyframe_message(sc, i))
                w.add_message(kid, log_time=k.t_ns, data=data, publish_time=k.t_ns, sequence=i)
            f.seek(0)
            for m in make_reader(f).iter_metadata():
                if m.name != KEYFRAME_METADATA:
                    w.add_metadata(m.name, dict(m.metadata))
            f.seek(0)
            for a in make_reader(f).iter_attachments():
                w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            w.add_metadata(KEYFRAME_METADATA, summary(sc))
            w.finish()
            o.flush()
            os.fsync(o.fileno())
        os.replace(tmp, out)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _convert(src: Path, sc: Sidecar, out: Path) -> None:
    with open_episode(src) as ep, McapEpisodeWriter(out) as w:
        # Messages go in log-time order across topics, as a recorder would have written them.
        streams: list[tuple[int, str, str]] = []
        for topic in sorted(ep.topics):
            info = ep.topics[topic]
            if info.count:
                streams.extend((int(t), topic, info.msgtype) for t in info.times_ns)
        streams.sort()
        by_topic: dict[str, dict[int, Any]] = {}
        for t, topic, msgtype in streams:
            if topic not in by_topic or t not in by_topic[topic]:
                times = ep.topics[topic].times_ns
                j = int(np.searchsorted(times, t))
                by_topic[topic] = ep.reader.fetch(topic, [int(x) for x in times[j : j + 64]])
            try:
                w.write(topic, msgtype, t, by_topic[topic][t])
            except (KeyError, TypeError, AttributeError, ValueError) as e:
                raise ExportError(
                    f"{src}: {topic} ({msgtype}) cannot be written as ROS 2 CDR "
                    f"({type(e).__name__}); export only MCAP sources or convert this topic"
                ) from None
        for i, k in enumerate(sc.keyframes):
            w.write(KEYFRAME_TOPIC, M.STRING, k.t_ns, M.string(keyframe_message(sc, i)))
        for name, rec in ep.index.metadata.items():
            if name != KEYFRAME_METADATA:
                w.write_metadata(name, rec)
        w.write_metadata(KEYFRAME_METADATA, summary(sc))
