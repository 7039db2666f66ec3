"""ROS 1 `.bag` files and compressed ROS 2 bag folders, through `rosbags`.

(Uncompressed ROS 2 bag folders are read file by file: `rosbag2_folder`.)
`AnyReader` deserializes with the message definitions stored in the bag, so no ROS install
is needed. ROS 1 bags carry a per-connection index of log times that rosbags loads on open:
indexing uses it and reads no chunk (each chunk's place is checked against the file size);
ROS 2 bags are indexed by one pass over the raw records (payloads are not deserialized).
Fetching uses time-windowed reads for ROS 2 (an SQL range or an MCAP seek) and one filtered
linear pass for ROS 1, whose seeks walk the index from the start on every call.
"""

from __future__ import annotations

import contextlib
import logging
from collections import defaultdict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.interfaces import Connection
from rosbags.typesys import Stores, get_typestore

from data_schemas.episode import EpisodeIndex, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import check_sqlite_file, normalize_msgtype, unreadable

log = logging.getLogger(__name__)


class RosbagReader:
    """Reader for a ROS 1 `.bag` file or a ROS 2 bag folder."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.format = "rosbag1" if path.suffix == ".bag" else "rosbag2"
        self._reader: AnyReader | None = None
        self._conns: dict[str, list[Connection]] = defaultdict(list)

    def _open(self) -> AnyReader:
        if self._reader is None:
            try:
                reader = AnyReader([self.path])
                try:
                    reader.open()
                except AnyReaderError as e:
                    if "no type definitions" not in str(e):
                        raise
                    # Foxy–Humble bags store none: read them with Humble's (same for the
                    # sensor_msgs and std_msgs types episodes use).
                    log.warning(
                        "%s: the bag stores no message definitions; assumed ROS 2 humble's",
                        self.path,
                    )
                    reader = AnyReader(
                        [self.path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)
                    )
                    reader.open()
            except Exception as e:  # rosbags raises its own errors, sqlite3 and yaml ones too
                raise unreadable(self.path, e) from None
            self._reader = reader
            for c in reader.connections:
                self._conns[c.topic].append(c)
        return self._reader

    def close(self) -> None:
        if self._reader is not None:
            with contextlib.suppress(Exception):
                self._reader.close()
            self._reader = None

    def index(self) -> EpisodeIndex:
        reader = self._open()
        try:
            times: dict[str, list[int]] = defaultdict(list)
            ros1_indexes = self._ros1_indexes(reader)
            if ros1_indexes is not None:
                for topic, conns in self._conns.items():
                    for c in conns:
                        times[topic].extend(e.time for e in ros1_indexes.get(c.id, []))
                self._check_ros1_chunks(reader)
            else:
                for db in sorted(self.path.glob("*.db3")):
                    check_sqlite_file(db)
                for c, t, _raw in reader.messages():
                    times[c.topic].append(t)
                self._check_counts(times)
        except EpisodeError:
            raise
        except Exception as e:
            raise unreadable(self.path, e) from None
        infos = {
            topic: TopicInfo(
                topic,
                normalize_msgtype(conns[0].msgtype),
                np.array(sorted(times.get(topic, [])), dtype=np.int64),
            )
            for topic, conns in self._conns.items()
        }
        nonempty = [i.times_ns for i in infos.values() if i.count]
        start = int(min(t[0] for t in nonempty)) if nonempty else 0
        end = int(max(t[-1] for t in nonempty)) if nonempty else 0
        return EpisodeIndex(self.path, self.format, infos, start, end, {})

    def _check_counts(self, times: dict[str, list[int]]) -> None:
        """metadata.yaml records each topic's message count: fewer messages read means the
        storage lost some."""
        for topic, conns in self._conns.items():
            expected = sum(c.msgcount for c in conns)
            if expected and len(times.get(topic, [])) != expected:
                raise EpisodeError(
                    f"{self.path}: {topic} has {len(times.get(topic, []))} "
                    f"messages, metadata.yaml says {expected}; the bag is "
                    "incomplete, copy or record it again"
                )

    def _check_ros1_chunks(self, reader: AnyReader) -> None:
        """The index (at the end of the file) can be intact while chunk data is cut off or
        misplaced: check every chunk the index names lies inside the file, without reading
        the chunks (their data is read, and CRC-free ROS 1 records checked, when fetched)."""
        size = self.path.stat().st_size
        chunks = getattr(reader.readers[0], "chunks", {}) or {}
        for pos, chunk in chunks.items():
            if not 0 < pos < chunk.datapos <= chunk.datapos + chunk.datasize <= size:
                raise EpisodeError(
                    f"{self.path}: chunk at byte {pos} runs past the end of the file "
                    f"({size} bytes); the bag is truncated, copy it again or run "
                    "`rosbag reindex`"
                )

    @staticmethod
    def _ros1_indexes(reader: AnyReader) -> dict[int, Any] | None:
        if reader.is2:
            return None
        sub = reader.readers[0]
        return getattr(sub, "indexes", None)

    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        reader = self._open()
        conns = self._conns.get(topic, [])
        if not conns or not times_ns:
            return {}
        wanted = set(int(t) for t in times_ns)
        out: dict[int, Any] = {}
        try:
            if reader.is2:
                for t in sorted(wanted):
                    for c, ts, raw in reader.messages(connections=conns, start=t, stop=t + 1):
                        if ts == t and t not in out:
                            out[t] = reader.deserialize(raw, c.msgtype)
            else:
                for c, ts, raw in reader.messages(
                    connections=conns, start=min(wanted), stop=max(wanted) + 1
                ):
                    if ts in wanted and ts not in out:
                        out[ts] = reader.deserialize(raw, c.msgtype)
        except Exception as e:
            raise unreadable(self.path, e) from None
        return out

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        reader = self._open()
        conns = self._conns.get(topic, [])
        if not conns:
            return
        try:
            rows = [
                (ts, reader.deserialize(raw, c.msgtype))
                for c, ts, raw in reader.messages(connections=conns)
            ]
        except Exception as e:
            raise unreadable(self.path, e) from None
        yield from rows
