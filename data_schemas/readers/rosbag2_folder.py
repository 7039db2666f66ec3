"""ROS 2 bag folders (`metadata.yaml` + storage files), each storage file read directly.

- mcap storage: every `.mcap` file through `McapFileReader`, so the files' own indexes are
  used (no payload read where there is an index) and each schema is parsed on first use.
- sqlite3 storage: every `.db3` file through SQL (`Sqlite3FileReader`): log times come
  from the `messages` table without touching `data`; definitions from the
  `message_definitions` table (Iron and later) or, for Foxy–Humble bags that have none, a
  default typestore of the distribution `metadata.yaml` names (Humble when it names none).

`metadata.yaml` lists the files, in order, and each topic's message count; its QoS profiles
are not compared with the storage's (they often differ and say nothing about the data).
Fewer messages in the storage than `metadata.yaml` counts means a lost part: refused.
Bags compressed by rosbag2 (`compression_mode`) go through `rosbags` (`RosbagReader`).
"""

from __future__ import annotations

import logging
import os
import sqlite3
from collections.abc import Iterator, Sequence
from pathlib import Path, PurePath
from typing import Any
from urllib.parse import quote

import numpy as np
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from ruamel.yaml import YAML

from data_schemas.episode import EpisodeIndex, EpisodeReader, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import (
    LazyHandle,
    check_sqlite_file,
    normalize_msgtype,
    translated_errors,
)
from data_schemas.readers.mcap_decode import idl_body
from data_schemas.readers.mcap_file import McapFileReader

log = logging.getLogger(__name__)

#: metadata.yaml `ros_distro` -> typestore, for bags that store no definitions.
DISTROS = {s.value.removeprefix("ros2_"): s for s in Stores if s.value.startswith("ros2_")}
DEFAULT_DISTRO = "humble"
METADATA_NAME = "bpp.reader"
_WARNED: set[Path] = set()


def load_metadata(folder: Path) -> dict[str, Any]:
    """`rosbag2_bagfile_information` of `folder/metadata.yaml`. Raises `EpisodeError`."""
    path = folder / "metadata.yaml"
    try:
        doc = YAML(typ="safe").load(path.read_text())
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("not a mapping")
    except Exception as e:
        detail = str(e).splitlines()[0][:120] if str(e) else type(e).__name__
        raise EpisodeError(
            f"{path}: unreadable ({detail}); copy the bag again or rebuild it with "
            f"`ros2 bag reindex {folder}`"
        ) from None
    return info


def open_bag2(path: Path) -> EpisodeReader:
    """The reader for the ROS 2 bag folder at `path` (see the module docstring)."""
    from data_schemas.readers.rosbag import RosbagReader

    try:
        info = load_metadata(path)
    except EpisodeError:
        return RosbagReader(path)  # reports the unreadable metadata.yaml on index()
    storage = str(info.get("storage_identifier", ""))
    compressed = str(info.get("compression_mode", "") or "").lower() not in ("", "none")
    if compressed or storage not in ("mcap", "sqlite3"):
        return RosbagReader(path)
    return Bag2FolderReader(path, info)


def _distro(info: dict[str, Any]) -> str:
    """The ROS 2 distribution a bag names (`ros_distro`, Jazzy and later), else the one its
    metadata version implies: 4 is Foxy's, later ones Humble's."""
    named = str(info.get("ros_distro") or "").lower()
    if named in DISTROS:
        return named
    try:
        return "foxy" if int(info.get("version", 0)) <= 4 else DEFAULT_DISTRO
    except (TypeError, ValueError):
        return DEFAULT_DISTRO


class Sqlite3FileReader:
    """One rosbag2 `.db3` file, read with SQL (log times without payloads)."""

    format = "rosbag2"

    def __init__(self, path: Path, distro: str) -> None:
        self.path = path
        self.distro = distro
        self.assumed: str | None = None  # the distribution whose definitions were assumed
        self._db: LazyHandle[sqlite3.Connection] = LazyHandle(self._open)
        self._topic_ids: dict[str, int] = {}
        self._types: dict[str, str] = {}
        self._defs: dict[str, tuple[str, str]] = {}  # type -> (encoding, text)
        self._store: Any = None
        self._registered: set[str] = set()

    def _open(self) -> sqlite3.Connection:
        try:
            uri = f"file:{quote(os.fsencode(self.path))}?mode=ro"  # any file name
            return sqlite3.connect(uri, uri=True)
        except sqlite3.Error as e:
            raise EpisodeError(f"{self.path}: cannot open ({e}); copy the bag again") from None

    def close(self) -> None:
        self._db.close()

    def index(self) -> EpisodeIndex:
        with translated_errors(self.path):
            return self._index()

    def _index(self) -> EpisodeIndex:
        check_sqlite_file(self.path)
        db = self._db.get()
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
        for tid, name, msgtype in db.execute("SELECT id, name, type FROM topics"):
            self._topic_ids[name] = int(tid)
            self._types[name] = normalize_msgtype(msgtype)
        if "message_definitions" in tables:
            for typ, enc, text in db.execute(
                "SELECT topic_type, encoding, encoded_message_definition FROM message_definitions"
            ):
                if text:
                    self._defs[normalize_msgtype(typ)] = (str(enc), str(text))
        by_id: dict[int, list[int]] = {tid: [] for tid in self._topic_ids.values()}
        for tid, t in db.execute("SELECT topic_id, timestamp FROM messages"):
            by_id.setdefault(int(tid), []).append(int(t))
        infos = {
            name: TopicInfo(
                name, self._types[name], np.sort(np.array(by_id.get(tid, []), dtype=np.int64))
            )
            for name, tid in self._topic_ids.items()
        }
        self._store = get_typestore(Stores.ROS2_HUMBLE)
        if not self._defs:
            self.assumed = self.distro
            self._store = get_typestore(DISTROS.get(self.distro, Stores.ROS2_HUMBLE))
        nonempty = [i.times_ns for i in infos.values() if i.count]
        start = int(min(t[0] for t in nonempty)) if nonempty else 0
        end = int(max(t[-1] for t in nonempty)) if nonempty else 0
        return EpisodeIndex(self.path, self.format, infos, start, end, {})

    def _deserialize(self, topic: str, raw: bytes) -> Any:
        msgtype = self._types[topic]
        if msgtype not in self._registered:
            try:
                self._register(msgtype)
            except Exception as e:
                raise EpisodeError(
                    f"{self.path}: {topic}: cannot parse the definition of {msgtype} ({e}); "
                    "only this topic is unreadable (for a camera, pick another with --camera)"
                ) from None
            self._registered.add(msgtype)
        return self._store.deserialize_cdr(raw, msgtype)

    def _register(self, msgtype: str) -> None:
        if msgtype in self._defs:
            enc, text = self._defs[msgtype]
            types = (
                get_types_from_idl(idl_body(text))
                if enc == "ros2idl"
                else get_types_from_msg(text, msgtype)
            )
            self._store.register({k: v for k, v in types.items() if k not in self._store.fielddefs})
        if msgtype not in self._store.fielddefs:
            raise ValueError(
                f"the bag stores no definition of it and ROS 2 {self.assumed or self.distro} "
                "has none"
            )

    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        with translated_errors(self.path):
            tid = self._topic_ids.get(topic)
            if tid is None or not times_ns:
                return {}
            wanted = sorted({int(t) for t in times_ns})
            out: dict[int, Any] = {}
            db = self._db.get()
            for s in range(0, len(wanted), 500):
                part = wanted[s : s + 500]
                marks = ",".join("?" * len(part))
                rows = db.execute(
                    f"SELECT timestamp, data FROM messages WHERE topic_id = ? "
                    f"AND timestamp IN ({marks}) ORDER BY id",
                    [tid, *part],
                )
                for t, data in rows:
                    if int(t) not in out:
                        out[int(t)] = self._deserialize(topic, bytes(data))
            return out

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        tid = self._topic_ids.get(topic)
        if tid is None:
            return
        with translated_errors(self.path):
            rows = self._db.get().execute(
                "SELECT timestamp, data FROM messages WHERE topic_id = ? ORDER BY timestamp, id",
                [tid],
            )
            out = [(int(t), self._deserialize(topic, bytes(d))) for t, d in rows]
        yield from out


class Bag2FolderReader:
    """A ROS 2 bag folder: its storage files (one or more) read as one episode."""

    format = "rosbag2"

    def __init__(self, path: Path, info: dict[str, Any]) -> None:
        self.path = path
        self._info = info
        self._parts: list[McapFileReader | Sqlite3FileReader] = []
        self._where: dict[str, list[tuple[int, np.ndarray]]] = {}  # topic -> (part, times)

    def close(self) -> None:
        for p in self._parts:
            p.close()

    def _files(self) -> list[Path]:
        try:
            names = [str(x) for x in self._info["relative_file_paths"]]
        except (KeyError, TypeError):
            raise EpisodeError(
                f"{self.path}/metadata.yaml: no relative_file_paths; rebuild it with "
                f"`ros2 bag reindex {self.path}`"
            ) from None
        files = [self.path / PurePath(n).name for n in names]
        missing = [f.name for f in files if not f.is_file()]
        if missing:
            raise EpisodeError(
                f"{self.path}: storage file {missing[0]} named by metadata.yaml is missing; "
                "copy the whole bag folder again"
            )
        return files

    def index(self) -> EpisodeIndex:
        storage = self._info.get("storage_identifier")
        distro = _distro(self._info)
        for f in self._files():
            self._parts.append(
                McapFileReader(f) if storage == "mcap" else Sqlite3FileReader(f, distro)
            )
        merged: dict[str, list[np.ndarray]] = {}
        types: dict[str, str] = {}
        metadata: dict[str, dict[str, str]] = {}
        for n, part in enumerate(self._parts):
            idx = part.index()
            metadata.update(idx.metadata)
            for topic, ti in idx.topics.items():
                types.setdefault(topic, ti.msgtype)
                merged.setdefault(topic, []).append(ti.times_ns)
                self._where.setdefault(topic, []).append((n, ti.times_ns))
        assumed = sorted(
            {p.assumed for p in self._parts if isinstance(p, Sqlite3FileReader) and p.assumed}
        )
        if assumed and self.path not in _WARNED:
            _WARNED.add(self.path)  # once per bag and process, however often it is opened
            log.warning(
                "%s: the bag stores no message definitions (a Foxy–Humble sqlite3 bag); "
                "assumed ROS 2 %s's",
                self.path,
                assumed[0],
            )
        if assumed:
            metadata[METADATA_NAME] = {"assumed_definitions": f"ros2_{assumed[0]}"}
        infos = {
            t: TopicInfo(t, types[t], np.sort(np.concatenate(arrs)).astype(np.int64))
            for t, arrs in merged.items()
        }
        self._check_counts(infos)
        nonempty = [i.times_ns for i in infos.values() if i.count]
        start = int(min(t[0] for t in nonempty)) if nonempty else 0
        end = int(max(t[-1] for t in nonempty)) if nonempty else 0
        return EpisodeIndex(self.path, self.format, infos, start, end, metadata)

    def _check_counts(self, infos: dict[str, TopicInfo]) -> None:
        """metadata.yaml records each topic's message count: fewer messages read means the
        storage lost some."""
        for entry in self._info.get("topics_with_message_count") or []:
            try:
                topic = str(entry["topic_metadata"]["name"])
                expected = int(entry["message_count"])
            except (KeyError, TypeError, ValueError):
                continue
            have = infos[topic].count if topic in infos else 0
            if expected and have < expected:
                raise EpisodeError(
                    f"{self.path}: {topic} has {have} messages, metadata.yaml says "
                    f"{expected}; the bag is incomplete, copy or record it again"
                )

    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        out: dict[int, Any] = {}
        want = np.asarray(sorted({int(t) for t in times_ns}), dtype=np.int64)
        for n, times in self._where.get(topic, []):
            mine = want[np.isin(want, times)]
            if mine.size:
                out.update(self._parts[n].fetch(topic, [int(t) for t in mine]))
        return out

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        rows: list[tuple[int, Any]] = []
        for n, _ in self._where.get(topic, []):
            rows.extend(self._parts[n].iter_topic(topic))
        rows.sort(key=lambda r: r[0])
        yield from rows
