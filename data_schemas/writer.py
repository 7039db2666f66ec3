"""Writing episodes as ROS 2 MCAP files (CDR payloads, `ros2msg` schemas).

Chunks are ~1 MiB and uncompressed by default: compressing chunks of JPEG payloads saves
only about 0.5% of the file, while lz4/zstd chunks slow down the per-query seeks the labeler
depends on (each fetch must decompress a whole chunk). The file
appears under its final name only once complete (temp file, fsync, rename).
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from data_schemas.messages import TYPESTORE


class McapEpisodeWriter:
    """Write ROS 2 messages to an MCAP episode.

    ```
    with McapEpisodeWriter(path) as w:
        w.write("/cam_wrist/image/compressed", COMPRESSED_IMAGE, t_ns, compressed_image(t_ns, jpg))
        w.write_metadata("bpp.episode", {"task": "drawer_search"})
    ```
    """

    def __init__(self, path: Path, chunk_size: int = 1 << 20, compression: str = "none") -> None:
        self.path = path
        path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = path.with_name(f".{path.name}.part")
        self._f = open(self._tmp, "wb")  # noqa: SIM115 - closed in close()
        comp = {
            "none": CompressionType.NONE,
            "zstd": CompressionType.ZSTD,
            "lz4": CompressionType.LZ4,
        }[compression]
        self._w = Writer(self._f, chunk_size=chunk_size, compression=comp)
        self._w.start(profile="ros2", library="bpp")
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._seq: dict[str, int] = {}
        self._closed = False

    def _channel(self, topic: str, msgtype: str) -> int:
        if topic in self._channels:
            return self._channels[topic]
        if msgtype not in self._schemas:
            text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
            self._schemas[msgtype] = self._w.register_schema(msgtype, "ros2msg", text.encode())
        cid = self._w.register_channel(topic, "cdr", self._schemas[msgtype])
        self._channels[topic] = cid
        return cid

    def write(self, topic: str, msgtype: str, t_ns: int, msg: Any) -> None:
        """Write `msg` (a rosbags message object of `msgtype`) logged at `t_ns`, ns."""
        cid = self._channel(topic, msgtype)
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        data = bytes(TYPESTORE.serialize_cdr(msg, msgtype))
        self._w.add_message(cid, log_time=t_ns, publish_time=t_ns, data=data, sequence=seq)

    def write_metadata(self, name: str, data: dict[str, str]) -> None:
        self._w.add_metadata(name, {k: str(v) for k, v in data.items()})

    def close(self) -> None:
        """Finish the file and move it to its final name."""
        if self._closed:
            return
        self._closed = True
        self._w.finish()
        self._f.flush()
        os.fsync(self._f.fileno())
        self._f.close()
        os.replace(self._tmp, self.path)

    def abort(self) -> None:
        """Drop the partial file."""
        if not self._closed:
            self._closed = True
            self._f.close()
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self._tmp)

    def __enter__(self) -> McapEpisodeWriter:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()
