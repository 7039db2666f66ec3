"""Episode readers: a registry from format name to reader, discovery and `open_episode`.

Third-party formats plug in through the `bpp.readers` entry-point group: an entry point
named FORMAT resolving to a class with `detect(path) -> bool` (a staticmethod) and the
`EpisodeReader` protocol.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from importlib.metadata import entry_points
from pathlib import Path

from data_schemas.episode import Episode, EpisodeReader
from data_schemas.errors import EpisodeError
from data_schemas.readers.aloha_hdf5 import AlohaHdf5Reader, is_aloha
from data_schemas.readers.lerobot import (
    LeRobotReader,
    dataset_episodes,
    is_lerobot_episode,
    is_lerobot_root,
)
from data_schemas.readers.mcap_file import McapFileReader
from data_schemas.readers.rosbag import RosbagReader


def _is_mcap(p: Path) -> bool:
    return p.is_file() and p.suffix == ".mcap"


def _is_bag1(p: Path) -> bool:
    return p.is_file() and p.suffix == ".bag"


def _is_bag2(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


#: format name -> (detector, reader factory). Order matters only for discovery output.
READERS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]] = {
    "mcap": (_is_mcap, McapFileReader),
    "rosbag1": (_is_bag1, RosbagReader),
    "rosbag2": (_is_bag2, RosbagReader),
    "aloha_hdf5": (is_aloha, AlohaHdf5Reader),
    "lerobot": (is_lerobot_episode, LeRobotReader),
}

#: Folders that hold many episodes, each listed under a virtual path that a reader above
#: detects: name -> (detector, lister). A LeRobot dataset root lists `<root>/episode_NNNNNN`.
COLLECTIONS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], list[Path]]]] = {
    "lerobot": (is_lerobot_root, dataset_episodes),
}


def _collection(p: Path) -> list[Path] | None:
    for detect, members in COLLECTIONS.values():
        if detect(p):
            return members(p)
    return None


def content_sha256(path: Path) -> str | None:
    """The content hash a reader defines for its episodes (`content_sha256(path)` on the
    reader class, for episodes that are not plain files or folders), else None."""
    fmt = format_of(path)
    factory = all_readers()[fmt][1] if fmt is not None else None
    hook = getattr(factory, "content_sha256", None)
    return hook(path) if hook is not None else None


def _plugins() -> dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]]:
    found = {}
    for ep in entry_points(group="bpp.readers"):
        cls = ep.load()
        found[ep.name] = (cls.detect, cls)
    return found


def all_readers() -> dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]]:
    return {**READERS, **_plugins()}


def format_of(path: Path) -> str | None:
    """The format name of an episode at `path`, or None when it is not an episode."""
    for name, (detect, _) in all_readers().items():
        if detect(path):
            return name
    return None


def discover(paths: Iterable[Path]) -> list[Path]:
    """Episodes named by `paths`: each is an episode or a folder searched recursively.

    Files inside a ROS 2 bag folder belong to that bag and are not listed on their own.
    Raises `EpisodeError` for a path that does not exist.
    """
    found: list[Path] = []
    for p in paths:
        if format_of(p) is not None:  # before exists(): virtual episode paths exist in no folder
            found.append(p)
            continue
        if not p.exists():
            raise EpisodeError(f"{p}: no such file or folder")
        members = _collection(p)
        if members is not None:
            found.extend(members)
            continue
        if not p.is_dir():
            raise EpisodeError(
                f"{p}: not an episode (expected *.mcap, *.bag, *.hdf5, a ROS 2 bag "
                "folder with metadata.yaml or a LeRobot dataset with meta/info.json)"
            )
        found.extend(_walk(p))
    seen: set[Path] = set()
    out = []
    for p in found:
        if p not in seen:
            seen.add(p)
            out.append(p)
    return out


def _walk(folder: Path) -> list[Path]:
    out: list[Path] = []
    for child in sorted(folder.iterdir()):
        if child.name.startswith("."):
            continue
        if format_of(child) is not None:
            out.append(child)
        elif (members := _collection(child)) is not None:
            out.extend(members)
        elif child.is_dir() and not child.is_symlink():
            out.extend(_walk(child))
    return out


def open_episode(path: Path) -> Episode:
    """Open and index the episode at `path`. Raises `EpisodeError` with a one-line message."""
    fmt = format_of(path)
    if fmt is None:
        raise EpisodeError(
            f"{path}: not an episode (expected *.mcap, *.bag, *.hdf5, a ROS 2 bag "
            "folder with metadata.yaml or a LeRobot episode <dataset>/episode_NNNNNN)"
        )
    reader = all_readers()[fmt][1](path)
    try:
        return Episode(reader)
    except BaseException:
        reader.close()
        raise
