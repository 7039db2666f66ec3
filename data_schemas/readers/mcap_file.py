"""ROS 2 MCAP files (CDR payloads), read through the `mcap` package.

Indexing reads the summary and each chunk's MessageIndex records, so it learns every
message's log time and position without decompressing a single chunk. Fetching decompresses
only the chunks that hold requested messages (the last one is kept, since 1 Hz queries of a
30 Hz camera land in the same 1 MiB chunk several times). Files without a usable index
(no summary, unchunked, truncated) fall back to one validating linear pass.
"""

from __future__ import annotations

import struct
from collections import defaultdict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.reader import NonSeekingReader, SeekingReader
from mcap.records import Chunk, ChunkIndex, Schema
from mcap.stream_reader import get_chunk_data_stream
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from data_schemas.episode import EpisodeIndex, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import normalize_msgtype, translated_errors

MAGIC = b"\x89MCAP0\r\n"
_MSG_HEADER = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_OP_MESSAGE = 0x05


class McapFileReader:
    """Reader for one `.mcap` file of ROS 2 CDR messages."""

    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._f: IO[bytes] | None = None
        self._typestore = get_typestore(Stores.ROS2_HUMBLE)
        self._msgtypes: dict[str, str] = {}  # topic -> msgtype
        # topic -> (times, chunk index or -1 when unindexed, offset in the chunk)
        self._locs: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._chunks: list[ChunkIndex] = []
        self._cached_chunk: tuple[int, bytes] | None = None
        self._indexed = False

    # -- lifecycle
    def _file(self) -> IO[bytes]:
        if self._f is None:
            try:
                self._f = open(self.path, "rb")  # noqa: SIM115 - kept open across fetches
            except OSError as e:
                raise EpisodeError(f"{self.path}: cannot open ({e.strerror})") from None
        return self._f

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    # -- index
    def index(self) -> EpisodeIndex:
        with translated_errors(self.path):
            return self._index()

    def _index(self) -> EpisodeIndex:
        f = self._file()
        f.seek(0)
        if f.read(len(MAGIC)) != MAGIC:
            raise EpisodeError(
                f"{self.path}: not an MCAP file (bad magic bytes); "
                "check the file is a ROS 2 .mcap recording"
            )
        f.seek(0)
        reader = SeekingReader(f, validate_crcs=True)
        summary = None
        try:
            summary = reader.get_summary()
        except Exception:
            summary = None  # truncated footer: the linear pass below decides
        per_topic: dict[str, list[tuple[int, int, int]]] = defaultdict(list)
        metadata: dict[str, dict[str, str]] = {}
        indexed = (
            summary is not None
            and summary.chunk_indexes
            and all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
        )
        if indexed:
            assert summary is not None
            topics = {cid: ch.topic for cid, ch in summary.channels.items()}
            self._register(summary.schemas.values(), summary.channels.values())
            self._chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
            for ci_idx, ci in enumerate(self._chunks):
                for cid, off in ci.message_index_offsets.items():
                    if cid not in topics:
                        raise EpisodeError(
                            f"{self.path}: message index names an unknown "
                            "channel; the file is corrupt"
                        )
                    for t, pos in self._read_message_index(f, off):
                        # A time outside its chunk's range means a damaged index; trusting it
                        # would stretch the episode (and its query schedule) arbitrarily.
                        if not ci.message_start_time <= t <= ci.message_end_time:
                            raise EpisodeError(
                                f"{self.path}: message index disagrees with its "
                                "chunk's time range; the file is corrupt"
                            )
                        per_topic[topics[cid]].append((t, ci_idx, pos))
            f.seek(0)
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        else:
            f.seek(0)
            lin = NonSeekingReader(f, validate_crcs=True)
            schemas: dict[int, Schema] = {}
            for schema, channel, message in lin.iter_messages(log_time_order=False):
                if schema is not None and schema.id not in schemas:
                    schemas[schema.id] = schema
                    self._register([schema], [channel])
                elif channel.topic not in self._msgtypes:
                    self._register([], [channel])
                per_topic[channel.topic].append((message.log_time, -1, 0))
            f.seek(0)
            metadata = {m.name: dict(m.metadata) for m in NonSeekingReader(f).iter_metadata()}
        self._indexed = bool(indexed)
        infos: dict[str, TopicInfo] = {}
        for topic, entries in per_topic.items():
            arr = np.array(sorted(entries), dtype=np.int64).reshape(-1, 3)
            self._locs[topic] = (arr[:, 0], arr[:, 1], arr[:, 2])
            infos[topic] = TopicInfo(topic, self._msgtypes.get(topic, ""), arr[:, 0].copy())
        for topic, msgtype in self._msgtypes.items():
            infos.setdefault(topic, TopicInfo(topic, msgtype, np.zeros(0, np.int64)))
        times = [i.times_ns for i in infos.values() if i.count]
        start = int(min(t[0] for t in times)) if times else 0
        end = int(max(t[-1] for t in times)) if times else 0
        return EpisodeIndex(self.path, self.format, infos, start, end, metadata)

    def _register(self, schemas: Any, channels: Any) -> None:
        by_id = {s.id: s for s in schemas}
        for s in by_id.values():
            if s.encoding == "ros2msg" and s.data:
                name = normalize_msgtype(s.name)
                if name not in self._typestore.fielddefs:
                    self._typestore.register(get_types_from_msg(s.data.decode(), name))
        for ch in channels:
            s = by_id.get(ch.schema_id)
            if s is not None:
                self._msgtypes[ch.topic] = normalize_msgtype(s.name)

    def _read_message_index(self, f: IO[bytes], offset: int) -> Iterator[tuple[int, int]]:
        f.seek(offset)
        head = f.read(1 + 8 + 2 + 4)
        if len(head) < 15 or head[0] != 0x07:
            raise EpisodeError(f"{self.path}: broken message index; the file is corrupt")
        (n_bytes,) = struct.unpack_from("<I", head, 11)
        body = f.read(n_bytes)
        if len(body) != n_bytes or n_bytes % 16:
            raise EpisodeError(f"{self.path}: truncated message index; the file is corrupt")
        pairs = np.frombuffer(body, dtype="<u8").reshape(-1, 2)
        for t, pos in pairs:
            yield int(t), int(pos)

    # -- fetch
    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        with translated_errors(self.path):
            return self._fetch(topic, times_ns)

    def _fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        if topic not in self._locs or not times_ns:
            return {}
        times, chunks, offsets = self._locs[topic]
        msgtype = self._msgtypes[topic]
        out: dict[int, Any] = {}
        if not self._indexed:
            wanted = set(times_ns)
            for t, raw in self._linear(topic, min(wanted), max(wanted)):
                if t in wanted and t not in out:
                    out[t] = self._typestore.deserialize_cdr(raw, msgtype)
            return out
        idx = np.searchsorted(times, np.asarray(times_ns, dtype=np.int64))
        for t, i in zip(times_ns, idx, strict=True):
            if i >= len(times) or times[i] != t:
                continue
            raw = self._message_at(int(chunks[i]), int(offsets[i]), int(t))
            out[int(t)] = self._typestore.deserialize_cdr(raw, msgtype)
        return out

    def _chunk_data(self, ci_idx: int) -> bytes:
        if self._cached_chunk is not None and self._cached_chunk[0] == ci_idx:
            return self._cached_chunk[1]
        ci = self._chunks[ci_idx]
        f = self._file()
        f.seek(ci.chunk_start_offset + 1 + 8)
        chunk = Chunk.read(ReadDataStream(f))
        stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(length)
        self._cached_chunk = (ci_idx, data)
        return data

    def _message_at(self, ci_idx: int, offset: int, t_ns: int) -> bytes:
        """Payload of the message record at `offset` of chunk `ci_idx`, checked against the
        index entry that pointed there (log time `t_ns`)."""
        data = self._chunk_data(ci_idx)
        if offset + 9 + _MSG_HEADER.size > len(data) or data[offset] != _OP_MESSAGE:
            raise EpisodeError(
                f"{self.path}: message index points at no message; the file is corrupt"
            )
        (length,) = struct.unpack_from("<Q", data, offset + 1)
        _, _, log_time, _ = _MSG_HEADER.unpack_from(data, offset + 9)
        if log_time != t_ns:
            raise EpisodeError(
                f"{self.path}: message index and message disagree on the log "
                "time; the file is corrupt"
            )
        start = offset + 9 + _MSG_HEADER.size
        end = offset + 9 + length
        if end > len(data):
            raise EpisodeError(f"{self.path}: message runs past its chunk; the file is corrupt")
        return data[start:end]

    def _linear(self, topic: str, t0: int, t1: int) -> Iterator[tuple[int, bytes]]:
        f = self._file()
        f.seek(0)
        for _, channel, message in NonSeekingReader(f, validate_crcs=True).iter_messages(
            topics=[topic], log_time_order=False
        ):
            if t0 <= message.log_time <= t1 and channel.topic == topic:
                yield message.log_time, message.data

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        if topic not in self._locs:
            return
        times = self._locs[topic][0]
        msgs = self.fetch(topic, [int(t) for t in times])
        for t in sorted(msgs):
            yield t, msgs[t]
