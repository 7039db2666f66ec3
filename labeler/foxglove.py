"""Foxglove's well-known schemas, JSON-encoded, for the channels `export_mcap` adds.

Foxglove reads a channel as one of its own types when the schema is named after it
(`foxglove.Event`, `foxglove.CompressedVideo`) and the messages follow that schema; with the
`jsonschema` schema encoding and `json` messages, byte fields are base64 strings. The field
names are those of the foxglove-sdk's schemas (`foxglove.messages.Event`: start_time,
end_time, metadata of KeyValuePair; `CompressedVideo`: timestamp, frame_id, data, format).
"""

from __future__ import annotations

import base64
import json
from typing import Any

SCHEMA_ENCODING = "jsonschema"
MESSAGE_ENCODING = "json"

_TIME = {
    "type": "object",
    "title": "time",
    "properties": {
        "sec": {"type": "integer", "minimum": 0},
        "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
    },
}

EVENT = "foxglove.Event"
EVENT_SCHEMA: dict[str, Any] = {
    "title": EVENT,
    "description": "A discrete event that occurred over a time range",
    "type": "object",
    "properties": {
        "start_time": {**_TIME, "description": "Event start time (inclusive)"},
        "end_time": {**_TIME, "description": "Event end time (inclusive)"},
        "metadata": {
            "type": "array",
            "description": "Additional key-value metadata. Keys must be unique.",
            "items": {
                "title": "foxglove.KeyValuePair",
                "type": "object",
                "properties": {"key": {"type": "string"}, "value": {"type": "string"}},
            },
        },
    },
}

COMPRESSED_VIDEO = "foxglove.CompressedVideo"
COMPRESSED_VIDEO_SCHEMA: dict[str, Any] = {
    "title": COMPRESSED_VIDEO,
    "description": "A single frame of a compressed video bitstream",
    "type": "object",
    "properties": {
        "timestamp": {**_TIME, "description": "Timestamp of video frame"},
        "frame_id": {"type": "string", "description": "Frame of reference for the video"},
        "data": {
            "type": "string",
            "contentEncoding": "base64",
            "description": "Compressed video frame data (one frame; keyframes carry the "
            "codec's configuration)",
        },
        "format": {"type": "string", "description": "Video format: h264, h265, vp9, av1"},
    },
}

#: Codecs Foxglove decodes, by FFmpeg's canonical codec name.
VIDEO_FORMATS = {"h264": "h264", "hevc": "h265", "vp9": "vp9", "av1": "av1"}


def schema_bytes(schema: dict[str, Any]) -> bytes:
    return json.dumps(schema).encode()


def time_json(t_ns: int) -> dict[str, int]:
    """`{"sec", "nsec"}` of a non-negative time in ns."""
    sec, nsec = divmod(max(0, int(t_ns)), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def event(start_ns: int, end_ns: int, metadata: dict[str, str]) -> bytes:
    """A `foxglove.Event` message (JSON), metadata keys in the given order."""
    return json.dumps(
        {
            "start_time": time_json(start_ns),
            "end_time": time_json(end_ns),
            "metadata": [{"key": k, "value": str(v)} for k, v in metadata.items()],
        }
    ).encode()


def compressed_video(t_ns: int, frame_id: str, data: bytes, fmt: str) -> bytes:
    """A `foxglove.CompressedVideo` message (JSON, data base64)."""
    return json.dumps(
        {
            "timestamp": time_json(t_ns),
            "frame_id": frame_id,
            "data": base64.b64encode(data).decode("ascii"),
            "format": fmt,
        }
    ).encode()
