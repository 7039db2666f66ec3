"""MCAP files of ROS 2 (CDR), ROS 1 (`ros1msg`), protobuf or JSON messages, read through `mcap`.

Indexing never deserializes a payload and, where the file has an index, never reads one:

- chunks with message indexes (what `ros2 bag record`'s default and our writer produce): the
  summary plus each chunk's MessageIndex records give every message's log time and place;
  no chunk is decompressed.
- chunks without message indexes (`IndexType.NONE`, chunk index only, the `fastwrite`
  preset): each chunk is decompressed once and its records walked, so every message's place
  is known and fetches still read only the chunks they need.
- no summary, unchunked files, channels missing from the summary: one walk over the
  file's records; unchunked message payloads are skipped with a seek, not read.

Fetching decompresses only the chunks that hold requested messages (the last one is kept,
since 1 Hz queries of a 30 Hz camera land in the same 1 MiB chunk several times). Schemas
are parsed on first use per topic (`mcap_decode`), so a topic whose schema cannot be parsed
fails only when it is read.
"""

from __future__ import annotations

import io
import struct
from collections import defaultdict
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.reader import SeekingReader
from mcap.records import Channel, Chunk, Metadata, Schema
from mcap.stream_reader import get_chunk_data_stream

from data_schemas.episode import EpisodeIndex, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import LazyHandle, placeholder, translated_errors
from data_schemas.readers.mcap_decode import Decoders, type_name

MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, length
_MSG_HEADER = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_METADATA = 0x07, 0x0C
#: Place of a message outside any chunk (unchunked files): its record's offset in the file.
IN_FILE = -1


class McapFileReader:
    """Reader for one `.mcap` file (see the module docstring for what it reads)."""

    format = "mcap"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: LazyHandle[IO[bytes]] = LazyHandle(self._open)
        self._decoders = Decoders()
        self._channels: dict[int, Channel] = {}
        self._schemas: dict[int, Schema] = {}
        self._topic_channel: dict[str, Channel] = {}
        # topic -> (times, chunk number or IN_FILE, offset in the chunk or the file, channel)
        self._locs: dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._chunks: list[int] = []  # file offset of each chunk record
        self._cached_chunk: tuple[int, bytes] | None = None
        self._size = 0

    # -- lifecycle
    def _open(self) -> IO[bytes]:
        try:
            return open(self.path, "rb")  # kept open across fetches; `close` closes it
        except OSError as e:
            raise EpisodeError(f"{self.path}: cannot open ({e.strerror})") from None

    def close(self) -> None:
        self._file.close()

    # -- index
    def index(self) -> EpisodeIndex:
        with translated_errors(self.path):
            return self._index()

    def _index(self) -> EpisodeIndex:
        f = self._file.get()
        f.seek(0, io.SEEK_END)
        self._size = f.tell()
        f.seek(0)
        if f.read(len(MAGIC)) != MAGIC:
            if (hint := placeholder(self.path)) is not None:
                raise hint
            raise EpisodeError(
                f"{self.path}: not an MCAP file (bad magic bytes); "
                "check the file is a ROS 2 .mcap recording"
            )
        f.seek(0)
        summary = None
        try:
            summary = SeekingReader(f, validate_crcs=True).get_summary()
        except Exception:
            summary = None  # truncated footer: the walk below decides
        per_topic: dict[int, list[tuple[int, int, int]]] = defaultdict(list)
        metadata: dict[str, dict[str, str]] = {}
        if summary is not None and summary.chunk_indexes:
            self._schemas.update(summary.schemas)
            self._channels.update(summary.channels)
            for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
                n = len(self._chunks)
                self._chunks.append(ci.chunk_start_offset)
                offsets = ci.message_index_offsets
                if ci.message_index_length > 0 and all(c in self._channels for c in offsets):
                    for cid, off in offsets.items():
                        for t, pos in self._read_message_index(f, off):
                            # A time outside its chunk's range means a damaged index; trusting
                            # it would stretch the episode (and its schedule) arbitrarily.
                            if not ci.message_start_time <= t <= ci.message_end_time:
                                raise EpisodeError(
                                    f"{self.path}: message index disagrees with its "
                                    "chunk's time range; the file is corrupt"
                                )
                            per_topic[cid].append((t, n, pos))
                else:  # no message index for this chunk: walk its records once
                    self._scan_records(self._chunk_data(n), n, per_topic, metadata)
            f.seek(0)
            reader = SeekingReader(f, validate_crcs=True)
            metadata.update({m.name: dict(m.metadata) for m in reader.iter_metadata()})
        else:
            self._walk_file(per_topic, metadata)
        return self._build_index(per_topic, metadata)

    def _build_index(
        self, per_topic: dict[int, list[tuple[int, int, int]]], metadata: dict[str, dict[str, str]]
    ) -> EpisodeIndex:
        infos: dict[str, TopicInfo] = {}
        by_topic: dict[str, list[tuple[int, int, int, int]]] = defaultdict(list)
        for cid, ch in sorted(self._channels.items()):
            # Several channels on one topic (publishers that came and went) are one topic,
            # typed by its first channel; each message keeps its channel for decoding.
            self._topic_channel.setdefault(ch.topic, ch)
            by_topic[ch.topic].extend((t, n, pos, cid) for t, n, pos in per_topic.get(cid, []))
        for topic, entries in by_topic.items():
            arr = np.array(sorted(entries), dtype=np.int64).reshape(-1, 4)
            self._locs[topic] = (arr[:, 0], arr[:, 1], arr[:, 2], arr[:, 3])
            ch = self._topic_channel[topic]
            schema = self._schemas.get(ch.schema_id)
            infos[topic] = TopicInfo(
                topic, type_name(schema, ch.message_encoding), arr[:, 0].copy()
            )
        unknown = set(per_topic) - set(self._channels)
        if unknown:
            raise EpisodeError(
                f"{self.path}: messages on channel {min(unknown)}, which no Channel record "
                "defines; the file is corrupt"
            )
        times = [i.times_ns for i in infos.values() if i.count]
        start = int(min(t[0] for t in times)) if times else 0
        end = int(max(t[-1] for t in times)) if times else 0
        return EpisodeIndex(self.path, self.format, infos, start, end, metadata)

    def _walk_file(
        self, per_topic: dict[int, list[tuple[int, int, int]]], metadata: dict[str, dict[str, str]]
    ) -> None:
        """One pass over the file's records: schemas, channels, metadata, chunks (walked
        inside) and unchunked messages (headers only). Raises on a cut or damaged file."""
        f = self._file.get()
        pos = len(MAGIC)
        while True:
            f.seek(pos)
            head = f.read(_RECORD.size)
            if len(head) < _RECORD.size:
                raise EpisodeError(
                    f"{self.path}: truncated (no footer); copy the file again, or run "
                    "`mcap recover` if the recorder was stopped before it finished"
                )
            op, length = _RECORD.unpack(head)
            body_at = pos + _RECORD.size
            if body_at + length > self._size:
                raise EpisodeError(
                    f"{self.path}: truncated (a record runs past the end of the file); copy "
                    "the file again, or run `mcap recover`"
                )
            if op == _OP_FOOTER:
                f.seek(body_at + length)
                if f.read() != MAGIC:
                    raise EpisodeError(
                        f"{self.path}: truncated (no closing magic after the footer); copy "
                        "the file again"
                    )
                return
            if op == _OP_CHUNK:
                n = len(self._chunks)
                self._chunks.append(pos)
                self._scan_records(self._chunk_data(n), n, per_topic, metadata)
            elif op == _OP_MESSAGE:
                cid, _, log_time, _ = _MSG_HEADER.unpack(f.read(_MSG_HEADER.size))
                per_topic[cid].append((log_time, IN_FILE, pos))
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
                self._record(op, f.read(length), metadata)
            pos = body_at + length

    def _scan_records(
        self,
        data: bytes,
        n: int,
        per_topic: dict[int, list[tuple[int, int, int]]],
        metadata: dict[str, dict[str, str]],
    ) -> None:
        """Walk the records of chunk `n` (its decompressed `data`)."""
        pos = 0
        while pos < len(data):
            if pos + _RECORD.size > len(data):
                raise EpisodeError(
                    f"{self.path}: chunk {n} ends inside a record; the file is corrupt"
                )
            op, length = _RECORD.unpack_from(data, pos)
            body = pos + _RECORD.size
            if body + length > len(data):
                raise EpisodeError(
                    f"{self.path}: a record runs past its chunk; the file is corrupt"
                )
            if op == _OP_MESSAGE:
                cid, _, log_time, _ = _MSG_HEADER.unpack_from(data, body)
                per_topic[cid].append((log_time, n, pos))
            elif op in (_OP_SCHEMA, _OP_CHANNEL, _OP_METADATA):
                self._record(op, data[body : body + length], metadata)
            pos = body + length

    def _record(self, op: int, body: bytes, metadata: dict[str, dict[str, str]]) -> None:
        stream = ReadDataStream(io.BytesIO(body))
        if op == _OP_SCHEMA:
            schema = Schema.read(stream)
            self._schemas.setdefault(schema.id, schema)
        elif op == _OP_CHANNEL:
            channel = Channel.read(stream)
            self._channels.setdefault(channel.id, channel)
        else:
            md = Metadata.read(stream)
            metadata[md.name] = dict(md.metadata)

    def _read_message_index(self, f: IO[bytes], offset: int) -> Iterator[tuple[int, int]]:
        f.seek(offset)
        head = f.read(1 + 8 + 2 + 4)
        if len(head) < 15 or head[0] != _OP_MESSAGE_INDEX:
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

    def _decoder(self, topic: str, cid: int) -> Any:
        ch = self._channels[cid]
        schema = self._schemas.get(ch.schema_id)
        try:
            return self._decoders.get(ch.message_encoding, schema)
        except Exception as e:
            name = schema.name if schema is not None else "(no schema)"
            raise EpisodeError(
                f"{self.path}: {topic}: cannot read its {ch.message_encoding} messages of "
                f"{name} ({str(e).splitlines()[0][:120] if str(e) else type(e).__name__}); "
                "only this topic is unreadable (for a camera, pick another with --camera)"
            ) from None

    def _fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        if topic not in self._locs or not times_ns:
            return {}
        times, chunks, offsets, cids = self._locs[topic]
        out: dict[int, Any] = {}
        idx = np.searchsorted(times, np.asarray(times_ns, dtype=np.int64))
        for t, i in zip(times_ns, idx, strict=True):
            if i >= len(times) or times[i] != t:
                continue
            raw = self._message_at(int(chunks[i]), int(offsets[i]), int(t))
            out[int(t)] = self._decoder(topic, int(cids[i]))(raw)
        return out

    def _chunk_data(self, n: int) -> bytes:
        if self._cached_chunk is not None and self._cached_chunk[0] == n:
            return self._cached_chunk[1]
        f = self._file.get()
        f.seek(self._chunks[n] + _RECORD.size)
        chunk = Chunk.read(ReadDataStream(f))
        stream, length = get_chunk_data_stream(chunk, validate_crc=True)
        data = stream.read(length)
        self._cached_chunk = (n, data)
        return data

    def _message_at(self, n: int, offset: int, t_ns: int) -> bytes:
        """Payload of the message record at `offset` of chunk `n` (of the file when
        `n` is IN_FILE), checked against the index entry that pointed there (`t_ns`)."""
        if n == IN_FILE:
            f = self._file.get()
            f.seek(offset)
            head = f.read(_RECORD.size + _MSG_HEADER.size)
            data, offset = head, 0
        else:
            data = self._chunk_data(n)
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
        if n == IN_FILE:
            payload = self._file.get().read(length - _MSG_HEADER.size)
            if len(payload) != length - _MSG_HEADER.size:
                raise EpisodeError(f"{self.path}: message runs past the end of the file")
            return payload
        start = offset + 9 + _MSG_HEADER.size
        end = offset + 9 + length
        if end > len(data):
            raise EpisodeError(f"{self.path}: message runs past its chunk; the file is corrupt")
        return data[start:end]

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        if topic not in self._locs:
            return
        times = self._locs[topic][0]
        msgs = self.fetch(topic, [int(t) for t in times])
        for t in sorted(msgs):
            yield t, msgs[t]
