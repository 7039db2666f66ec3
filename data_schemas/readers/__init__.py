"""Episode readers: a registry from format name to reader, discovery and `open_episode`.

Third-party formats plug in through the `bpp.readers` entry-point group: an entry point
named FORMAT resolving to a class with `detect(path) -> bool` (a staticmethod) and the
`EpisodeReader` protocol.
"""

from __future__ import annotations

import functools
import logging
import os
import re
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from importlib.metadata import entry_points
from pathlib import Path

from data_schemas.episode import Episode, EpisodeReader, HashesContent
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
from data_schemas.readers.rosbag2_folder import open_bag2

log = logging.getLogger(__name__)

NOT_AN_EPISODE = (
    "not an episode (expected *.mcap, *.bag, *.hdf5, a ROS 2 bag folder with metadata.yaml "
    "or a LeRobot dataset with meta/info.json)"
)


def _is_mcap(p: Path) -> bool:
    return p.suffix == ".mcap" and p.is_file()


def _is_bag1(p: Path) -> bool:
    return p.suffix == ".bag" and p.is_file()


def _is_bag2(p: Path) -> bool:
    return p.is_dir() and (p / "metadata.yaml").is_file()


#: format name -> (detector, reader factory). Order matters only for discovery output.
READERS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]] = {
    "mcap": (_is_mcap, McapFileReader),
    "rosbag1": (_is_bag1, RosbagReader),
    "rosbag2": (_is_bag2, open_bag2),
    "aloha_hdf5": (is_aloha, AlohaHdf5Reader),
    "lerobot": (is_lerobot_episode, LeRobotReader),
}

#: Folders that hold many episodes, each listed under a virtual path that a reader above
#: detects: name -> (detector, lister). A LeRobot dataset root lists `<root>/episode_NNNNNN`.
COLLECTIONS: dict[str, tuple[Callable[[Path], bool], Callable[[Path], list[Path]]]] = {
    "lerobot": (is_lerobot_root, dataset_episodes),
}


def content_sha256(path: Path) -> str | None:
    """The content hash a reader defines for its episodes (`content_sha256(path)` on the
    reader class, for episodes that are not plain files or folders), else None."""
    fmt = format_of(path)
    factory = all_readers()[fmt][1] if fmt is not None else None
    return factory.content_sha256(path) if isinstance(factory, HashesContent) else None


@functools.cache
def _plugins() -> dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]]:
    found = {}
    for ep in entry_points(group="bpp.readers"):
        cls = ep.load()
        found[ep.name] = (cls.detect, cls)
    return found


def all_readers() -> dict[str, tuple[Callable[[Path], bool], Callable[[Path], EpisodeReader]]]:
    """Built-in readers and the `bpp.readers` entry points (read once per process)."""
    return {**READERS, **_plugins()}


def format_of(path: Path) -> str | None:
    """The format name of an episode at `path`, or None when it is not an episode."""
    for name, (detect, _) in all_readers().items():
        if detect(path):
            return name
    return None


@dataclass(frozen=True)
class Found:
    """What discovery found under the paths it was given.

    `episodes`: (episode path, root) pairs in discovery order, each episode once; `root` is
    the folder PATH it was found under, or the folder holding an episode named directly.
    `problems`: one line per path or folder that could not be searched (naming it, the
    reason and the fix); discovery went on past each.
    """

    episodes: tuple[tuple[Path, Path], ...]
    problems: tuple[str, ...]

    @property
    def paths(self) -> list[Path]:
        return [ep for ep, _ in self.episodes]


def discover_items(paths: Iterable[Path]) -> Found:
    """Episodes named by `paths`: each is an episode or a folder searched recursively.

    Files inside a ROS 2 bag folder belong to that bag and are not listed on their own. A
    path that does not exist, or a folder that claims to be a dataset and is not one, is a
    problem line; the other paths and folders are still searched.
    """
    episodes: list[tuple[Path, Path]] = []
    problems: list[str] = []
    seen: set[str] = set()
    for p in paths:
        found: list[Path] = []
        try:
            root = _search(p, found, problems)
        except EpisodeError as e:
            problems.append(str(e))
            continue
        for ep in found:
            key = os.path.realpath(ep)
            if key not in seen:
                seen.add(key)
                episodes.append((ep, root))
    return Found(tuple(episodes), tuple(problems))


def discover(paths: Iterable[Path], on_problem: Callable[[str], None] | None = None) -> list[Path]:
    """Episode paths named by `paths` (see `discover_items`).

    Raises `EpisodeError` for a path given that cannot be searched (it does not exist, or
    is neither an episode nor a folder). A folder found inside one that cannot be searched
    is reported to `on_problem` (logged as a warning when None) and skipped.
    """
    out: list[Path] = []
    seen: set[str] = set()
    for p in paths:
        found: list[Path] = []
        nested: list[str] = []
        _search(p, found, nested)
        for msg in nested:
            (on_problem or log.warning)(msg)
        for ep in found:
            key = os.path.realpath(ep)
            if key not in seen:
                seen.add(key)
                out.append(ep)
    return out


def _search(p: Path, found: list[Path], problems: list[str]) -> Path:
    """Append the episodes under `p` to `found` and problems met inside it to `problems`.
    Returns the root `p` stands for. Raises `EpisodeError` when `p` itself is unusable."""
    if format_of(p) is not None:  # before exists(): virtual episode paths exist in no folder
        found.append(p)
        return p.parent
    if not p.exists():
        raise EpisodeError(f"{p}: no such file or folder")
    if not p.is_dir():
        raise EpisodeError(f"{p}: {NOT_AN_EPISODE}")
    _walk(p, found, problems)
    return p


def _walk(folder: Path, found: list[Path], problems: list[str]) -> None:
    for detect, members in COLLECTIONS.values():
        if detect(folder):
            try:
                found.extend(members(folder))
                return
            except EpisodeError as e:
                # Not (or not yet) a dataset we read: one line, then search it as a folder
                # (episodes may sit beside a foreign meta/info.json).
                problems.append(f"{e} (searched {folder} as a plain folder)")
    try:
        entries = sorted(os.scandir(folder), key=lambda d: d.name)
    except OSError as e:
        problems.append(f"{folder}: cannot list ({e.strerror}); check its permissions")
        return
    readers = all_readers()
    here: list[Path] = []
    db3 = 0
    for entry in entries:
        if entry.name.startswith("."):
            continue
        child = Path(entry.path)
        if any(detect(child) for detect, _ in readers.values()):
            here.append(child)
            found.append(child)
        elif entry.is_dir(follow_symlinks=False) or (
            entry.is_symlink() and any(detect(child) for detect, _ in COLLECTIONS.values())
        ):  # linked folders are not searched, linked datasets are listed
            _walk(child, found, problems)
        elif entry.name.endswith(".db3"):
            db3 += 1
    if db3:
        problems.append(
            f"{folder}: {db3} ROS 2 sqlite3 storage file(s) (*.db3) without metadata.yaml; "
            f"rebuild it with `ros2 bag reindex -s sqlite3 {folder}`, then label the folder"
        )
    problems.extend(_split_recordings(folder, here))


_SPLIT = re.compile(r"^(.+)_(\d+)\.mcap$")


def _split_recordings(folder: Path, episodes: list[Path]) -> list[str]:
    """A line for each `<name>_0.mcap, <name>_1.mcap, ...` group (rosbag2's split files) in a
    folder without metadata.yaml: each is read as an episode of its own."""
    groups: dict[str, list[str]] = {}
    for ep in episodes:
        m = _SPLIT.match(ep.name)
        if m:
            groups.setdefault(m.group(1), []).append(ep.name)
    return [
        f"{folder}: {', '.join(names[:2])}{', ...' if len(names) > 2 else ''} look like one "
        f"recording split in {len(names)} files without its metadata.yaml; each is labeled "
        f"as an episode of its own. To read them as one, run `ros2 bag reindex -s mcap {folder}`"
        for name, names in sorted(groups.items())
        if len(names) > 1 and "0" in {_SPLIT.match(n).group(2) for n in names}  # type: ignore[union-attr]
    ]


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
