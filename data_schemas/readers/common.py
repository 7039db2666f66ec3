"""Helpers shared by the readers."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path

from data_schemas.errors import EpisodeError


def normalize_msgtype(name: str) -> str:
    """ROS 2-style type name: `sensor_msgs/CompressedImage` -> `sensor_msgs/msg/CompressedImage`."""
    parts = name.split("/")
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return name


def unreadable(path: Path, err: BaseException) -> EpisodeError:
    """The one-line error for a container that fails to parse, whatever the library raised."""
    detail = str(err).splitlines()[0][:160] if str(err) else ""
    kind = type(err).__name__
    return EpisodeError(
        f"{path}: unreadable ({kind}{': ' + detail if detail else ''}); the file "
        "is truncated or corrupt, copy or record it again"
    )


@contextlib.contextmanager
def translated_errors(path: Path) -> Iterator[None]:
    """Turn whatever a container library raises into the one-line `EpisodeError`.

    The mcap reader raises struct.error, ValueError (CRC) or UnicodeDecodeError on damaged
    files, rosbags raw sqlite errors, h5py OSError: callers see `EpisodeError` only.
    """
    try:
        yield
    except EpisodeError:
        raise
    except Exception as e:
        raise unreadable(path, e) from None
