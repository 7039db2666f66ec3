"""Message decoders for MCAP channels, built lazily from a channel's schema.

An MCAP file names, per channel, a message encoding and a schema. Supported:

| message encoding | schema encoding | written by |
|---|---|---|
| `cdr` | `ros2msg`, `ros2idl` | rosbag2 (`ros2 bag record`), mcap_ros2, our writer |
| `ros1` | `ros1msg` | `mcap convert x.bag`, mcap_ros1 |
| `protobuf` | `protobuf` (FileDescriptorSet) | foxglove-sdk, Foxglove's recorder |
| `json` | `jsonschema` (or none) | foxglove-sdk and other JSON loggers |

A schema is parsed only when a message of its channel is first decoded, so one schema that
cannot be parsed (a Jazzy service-event type, say) costs only its own topics.
"""

from __future__ import annotations

import base64
import json
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

from mcap.records import Schema
from rosbags.typesys import Stores, get_types_from_idl, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from data_schemas.readers.common import normalize_msgtype

Decoder = Callable[[bytes], Any]

#: Fields of Foxglove's image schemas that hold bytes (base64 in their JSON encoding).
_JSON_BYTES_FIELDS = ("data",)


def type_name(schema: Schema | None, message_encoding: str) -> str:
    """The type a channel carries, ROS 2-style for ROS schemas (`sensor_msgs/msg/Image`),
    the schema's own name otherwise (`foxglove.CompressedImage`)."""
    if schema is None or not schema.name:
        return ""
    if schema.encoding in ("ros1msg", "ros2msg", "ros2idl") or message_encoding in ("cdr", "ros1"):
        return normalize_msgtype(schema.name)
    return schema.name


class Decoders:
    """Decoders per (message encoding, schema), made on first use and kept."""

    def __init__(self) -> None:
        self._ros2 = get_typestore(Stores.ROS2_HUMBLE)
        self._ros1 = get_typestore(Stores.EMPTY)
        self._made: dict[tuple[str, int], Decoder] = {}

    def get(self, message_encoding: str, schema: Schema | None) -> Decoder:
        """A function from a message's bytes to a message object. Raises ValueError with
        the reason when the encoding or schema cannot be read."""
        key = (message_encoding, id(schema))
        if key not in self._made:
            self._made[key] = self._make(message_encoding, schema)
        return self._made[key]

    def _make(self, enc: str, schema: Schema | None) -> Decoder:
        if enc == "json":
            return _json_decoder
        if schema is None:
            raise ValueError(f"{enc} messages without a schema cannot be decoded")
        name = type_name(schema, enc)
        if enc == "cdr":
            _register(self._ros2, schema, name)
            return lambda raw: self._ros2.deserialize_cdr(raw, name)
        if enc == "ros1":
            _register(self._ros1, schema, name)
            return lambda raw: self._ros1.deserialize_ros1(raw, name)
        if enc == "protobuf":
            return _protobuf_decoder(schema)
        raise ValueError(
            f"message encoding {enc!r} is not supported (supported: cdr, ros1, protobuf, json)"
        )


def _register(store: Typestore, schema: Schema, name: str) -> None:
    if name in store.fielddefs:
        return
    text = schema.data.decode()
    if schema.encoding == "ros2idl":
        types = get_types_from_idl(idl_body(text))
    elif schema.encoding in ("ros2msg", "ros1msg"):
        types = get_types_from_msg(text, name)
    else:
        raise ValueError(f"schema encoding {schema.encoding!r} does not fit ROS messages")
    # Dependencies already known keep their definition (the typestore refuses a second one).
    store.register({k: v for k, v in types.items() if k not in store.fielddefs})


def idl_body(text: str) -> str:
    """rosbag2 concatenates IDL files with `===...\\nIDL: name` separators."""
    sep = "=" * 80 + "\n"
    if not text.startswith(sep):
        return text
    return "\n".join(part.split("\n", 1)[1] for part in text.split(sep)[1:] if "\n" in part)


def _protobuf_decoder(schema: Schema) -> Decoder:
    try:
        from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
    except ImportError:
        raise ValueError(
            "protobuf messages need the protobuf package; install it with "
            "`pip install 'bpp[formats]'`"
        ) from None
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # files in dependency order, whatever order the set lists them in
        added = []
        for fd in pending:
            try:
                pool.Add(fd)
                added.append(fd)
            except (TypeError, KeyError):
                continue
        if not added:
            raise ValueError(f"protobuf schema {schema.name}: unresolved imports")
        pending = [fd for fd in pending if fd not in added]
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString


def _json_decoder(raw: bytes) -> Any:
    obj = json.loads(raw)
    if not isinstance(obj, dict):
        raise ValueError("a JSON message is not an object")
    for k in _JSON_BYTES_FIELDS:
        if isinstance(obj.get(k), str):
            obj[k] = base64.b64decode(obj[k])
    return SimpleNamespace(**obj)
