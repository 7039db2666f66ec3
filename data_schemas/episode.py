"""What an episode is: an index of topics and log times, plus on-demand message fetches.

Readers (`data_schemas.readers`) build an `EpisodeIndex` without deserializing payloads and
fetch only the messages a caller asks for. `Episode` adds the project's semantics on top:
which topics are cameras, the frame at a time (newest at or before it), the step timeline
(actions, else joint states, else the first camera) and the sim ground truth.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, overload, runtime_checkable

import numpy as np

from data_schemas.errors import EpisodeError
from data_schemas.images import IMAGE_TYPES, ImageFrame, frame_from_msg

GROUND_TRUTH_TOPIC = "/bpp/ground_truth"
#: Longest plausible episode. Longer spans come from damaged timestamps and would make
#: schedules (one query per second) explode.
MAX_EPISODE_NS = 24 * 3600 * 1_000_000_000
JOINT_STATE = "sensor_msgs/msg/JointState"


@dataclass(frozen=True)
class TopicInfo:
    """A topic's name, ROS 2-style message type and its messages' log times.

    `times_ns`: (N,) int64, ns, sorted ascending.
    """

    name: str
    msgtype: str
    times_ns: np.ndarray

    @property
    def count(self) -> int:
        return int(self.times_ns.shape[0])


@dataclass(frozen=True)
class StreamNames:
    """How a format names its streams in its own words, for flags and messages.

    Bags and MCAP name topics (the defaults). A LeRobot episode's topics are parquet columns
    (`/action` is the column `action`), an ALOHA episode's are HDF5 datasets (`/joint_states`
    is `/observations/qpos`). `own`: topic -> the format's name, also for the conventional
    topics a file lacks (so "no `action` column" can be said); `noun`: what one is called
    ("topic", "column", "HDF5 dataset"); `metavar`: the flag argument's name; `home`: where
    the streams are stored when that is not the episode path itself (a parquet file).
    """

    noun: str = "topic"
    metavar: str = "TOPIC"
    own: dict[str, str] = field(default_factory=dict)
    home: str = ""


@dataclass(frozen=True)
class EpisodeIndex:
    """Everything known about an episode without reading payloads.

    `start_ns`/`end_ns`: first and last log time over all topics, ns. `metadata` holds MCAP
    metadata records by name (empty for bags). `names`: the format's own stream names.
    """

    path: Path
    format: str
    topics: dict[str, TopicInfo]
    start_ns: int
    end_ns: int
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    names: StreamNames = field(default_factory=StreamNames)


class EpisodeReader(Protocol):
    """A container format. Implementations raise `EpisodeError` and nothing else."""

    path: Path

    def index(self) -> EpisodeIndex:
        """Topics, types and log times; reads the whole container's structure, no payloads."""
        ...

    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        """Deserialized messages of `topic` logged exactly at `times_ns`, keyed by log time."""
        ...

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        """All messages of `topic` in log-time order, deserialized: (t_ns, msg)."""
        ...

    def close(self) -> None: ...


@runtime_checkable
class HashesContent(Protocol):
    """A reader (factory) whose episodes are not plain files or folders (a LeRobot episode
    is rows of shared files), so it defines the content hash sidecars record itself."""

    @staticmethod
    def content_sha256(path: Path) -> str: ...


@overload
def newest_at_or_before(times_ns: np.ndarray, t_ns: int) -> int: ...
@overload
def newest_at_or_before(times_ns: np.ndarray, t_ns: np.ndarray) -> np.ndarray: ...
def newest_at_or_before(times_ns: np.ndarray, t_ns: int | np.ndarray) -> int | np.ndarray:
    """Index of the newest time <= t_ns in sorted `times_ns`, or -1 if none; for an array
    of times, (N,) int64 indices, one per entry."""
    i = np.searchsorted(times_ns, t_ns, side="right") - 1
    return i if isinstance(t_ns, np.ndarray) else int(i)


class Episode:
    """An opened episode: its index plus the project's view of cameras, steps and ground truth."""

    def __init__(self, reader: EpisodeReader) -> None:
        self.reader = reader
        self.index = reader.index()
        if not self.index.topics:
            raise EpisodeError(f"{self.path}: no messages; record the episode again")
        span = self.index.end_ns - self.index.start_ns
        if span > MAX_EPISODE_NS:
            raise EpisodeError(
                f"{self.path}: messages span {span / 3.6e12:.0f} h; the timestamps "
                "are damaged or this is not one episode. Split or re-record it."
            )

    # -- basics
    @property
    def path(self) -> Path:
        return self.reader.path

    @property
    def start_ns(self) -> int:
        return self.index.start_ns

    @property
    def end_ns(self) -> int:
        return self.index.end_ns

    @property
    def topics(self) -> dict[str, TopicInfo]:
        return self.index.topics

    def close(self) -> None:
        self.reader.close()

    # -- names in the format's own words
    @property
    def names(self) -> StreamNames:
        return self.index.names

    def own_name(self, topic: str) -> str:
        """`topic` as the format names it (a LeRobot column, an ALOHA HDF5 path)."""
        return self.names.own.get(topic, topic)

    def find_topic(self, name: str) -> str | None:
        """The topic a user's `name` stands for: a topic of the episode, or the format's own
        name of one (`action`, `observation.images.top`, `/observations/qpos`; an HDF5 path
        with or without its leading slash). None when nothing is called that."""
        if name in self.topics:
            return name
        want = name.lstrip("/")
        for topic, own in self.names.own.items():
            if topic in self.topics and (own == name or own.lstrip("/") == want):
                return topic
        return None

    def __enter__(self) -> Episode:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- cameras
    def all_image_topics(self) -> list[str]:
        """Every topic of an image type with messages, depth and every transport included."""
        return sorted(n for n, t in self.topics.items() if t.msgtype in IMAGE_TYPES and t.count)

    def image_topics(self) -> list[str]:
        """The colour cameras, sorted by name: image topics that are not depth streams, one
        image_transport variant per camera (`/compressed` preferred; see `colour_cameras`)."""
        return colour_cameras(self.all_image_topics())

    def select_cameras(self, selectors: Sequence[str], override: Sequence[str] = ()) -> list[str]:
        """Image topics to query.

        `override` (the `--camera` flags) names topics exactly (a depth topic too), or by
        the format's own names (`find_topic`);
        otherwise every colour camera whose name contains one of `selectors` (a task's
        camera selectors, e.g. "wrist"). Raises `EpisodeError` with the topics found when
        nothing matches.
        """
        every = self.all_image_topics()
        images = self.image_topics()
        if not every:
            found = ", ".join(sorted(self.topics)) or "nothing"
            raise EpisodeError(
                f"{self.path}: no image topic; found {found}. Pass --camera "
                "or record a sensor_msgs CompressedImage/Image topic."
            )
        if override:
            named = {c: self.find_topic(c) for c in override}
            missing = [c for c, t in named.items() if t not in every]
            if missing:
                raise EpisodeError(
                    f"{self.path}: camera {missing[0]} not found; image "
                    f"{self.names.noun}s: {', '.join(self.own_name(t) for t in every)}. "
                    "Fix --camera."
                )
            return list(dict.fromkeys(t for t in named.values() if t is not None))
        chosen = match_cameras(images, selectors)
        if not chosen:
            left_out = [t for t in every if t not in images]
            note = f" (not colour cameras: {', '.join(left_out)})" if left_out else ""
            raise EpisodeError(
                f"{self.path}: no camera matches {list(selectors)}; colour cameras: "
                f"{', '.join(images) or 'none'}{note}. Pass --camera TOPIC."
            )
        return chosen

    def frame_time_at(self, topic: str, t_ns: int) -> int | None:
        """Log time of the newest frame of `topic` at or before `t_ns`, ns; None if none yet."""
        times = self.topics[topic].times_ns
        i = newest_at_or_before(times, t_ns)
        return None if i < 0 else int(times[i])

    def frames(self, topic: str, times_ns: Sequence[int]) -> dict[int, ImageFrame]:
        """Frames of `topic` logged exactly at `times_ns` (from `frame_time_at`), by log time."""
        info = self.topics[topic]
        msgs = self.reader.fetch(topic, sorted(set(times_ns)))
        where = f"{self.path}: {topic}"
        missing = set(times_ns) - set(msgs)
        if missing:
            raise EpisodeError(
                f"{where}: {len(missing)} indexed frames could not be read; "
                "the file is corrupt, record or copy it again"
            )
        return {t: frame_from_msg(info.msgtype, m, t, where) for t, m in msgs.items()}

    def vector_topics(self) -> list[str]:
        """Topics with messages that may hold vectors, sorted: not images, not the sim
        ground truth."""
        return sorted(
            n
            for n, t in self.topics.items()
            if t.count and t.msgtype not in IMAGE_TYPES and n != GROUND_TRUTH_TOPIC
        )

    # -- steps
    def step_topic(self) -> str:
        """The topic that defines the step timeline: the action stream if there is one (the
        conventional `/action`, else the first vector topic whose name contains "action", as
        `data_schemas.streams` picks the actions), else joint states, else the first camera."""
        actions = [n for n in self.vector_topics() if "action" in n]
        if actions:
            return "/action" if "/action" in actions else actions[0]
        joints = sorted(n for n, t in self.topics.items() if t.msgtype == JOINT_STATE and t.count)
        if joints:
            return joints[0]
        images = self.image_topics()
        if images:
            return images[0]
        raise EpisodeError(
            f"{self.path}: no action, joint state or image topic for the step timeline"
        )

    def step_times(self) -> np.ndarray:
        """(S,) int64 log times of the step timeline, ns."""
        return self.topics[self.step_topic()].times_ns

    def step_at(self, t_ns: int) -> int:
        """Index of the newest step at or before `t_ns` (0 if t precedes the first step)."""
        return max(0, newest_at_or_before(self.step_times(), t_ns))

    # -- sim ground truth
    def has_ground_truth(self) -> bool:
        return GROUND_TRUTH_TOPIC in self.topics

    def ground_truth(self) -> list[tuple[int, dict[str, Any]]]:
        """Ground-truth records `(t_ns, {"signals": {...}, "oracle": [...]})` in time order."""
        if not self.has_ground_truth():
            raise EpisodeError(
                f"{self.path}: no {GROUND_TRUTH_TOPIC} topic; the stub VLM only "
                "labels sim episodes. Use --vlm gemini or --vlm openai."
            )
        out = []
        for t, msg in self.reader.iter_topic(GROUND_TRUTH_TOPIC):
            try:
                rec = json.loads(msg.data)
            except ValueError:
                raise EpisodeError(
                    f"{self.path}: {GROUND_TRUTH_TOPIC} at t={t} is not JSON"
                ) from None
            if not isinstance(rec, dict) or not isinstance(rec.get("signals"), dict):
                raise EpisodeError(f"{self.path}: {GROUND_TRUTH_TOPIC} at t={t} has no 'signals'")
            out.append((t, rec))
        return out

    def metadata(self, name: str) -> dict[str, str]:
        return self.index.metadata.get(name, {})


#: image_transport's sub-topic names: `<camera topic>/<transport>`.
TRANSPORTS = ("compressed", "compressedDepth", "theora", "ffmpeg", "h264", "zstd")


def is_depth_topic(topic: str) -> bool:
    """A depth stream by its name (RealSense, ZED and image_transport conventions:
    `/camera/depth/image_rect_raw`, `/camera/aligned_depth_to_color/image_raw`,
    `.../compressedDepth`)."""
    return "depth" in topic.lower()


def match_cameras(topics: Sequence[str], selectors: Sequence[str]) -> list[str]:
    """The topics whose name contains one of `selectors` (a task's camera selectors, e.g.
    "wrist"), in the order of `topics`; empty when none does (callers say the fix)."""
    return [t for t in topics if any(s in t for s in selectors)]


def colour_cameras(topics: Sequence[str]) -> list[str]:
    """`topics` less depth streams, keeping one image_transport variant per camera: the
    `/compressed` one when there is one, else the raw topic, else the first other one."""
    rank = {"compressed": 0, "": 1}
    best: dict[str, tuple[int, str]] = {}
    for t in topics:
        if is_depth_topic(t):
            continue
        base, _, last = t.rpartition("/")
        camera, transport = (base, last) if last in TRANSPORTS and base else (t, "")
        key = (rank.get(transport, 2), t)
        if camera not in best or key < best[camera]:
            best[camera] = key
    return sorted(t for _, t in best.values())


def vector_from_msg(msg: Any) -> np.ndarray:
    """A numeric vector from JointState (position), Float*MultiArray (data) or a Twist-like
    message. Returns (D,) float32."""
    for attr in ("position", "data"):
        v = getattr(msg, attr, None)
        if v is not None and not isinstance(v, bytes | str):
            return np.asarray(v, dtype=np.float32).reshape(-1)
    raise EpisodeError(f"cannot read a numeric vector from {type(msg).__name__}")
