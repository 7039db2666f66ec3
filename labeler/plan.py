"""From an episode to the list of VLM requests to send (synchronous I/O, run in a thread).

Only the frames the queries need are fetched: for each selected camera, the newest frame at
or before each query time (and the previous query's frame, which is the same set shifted by
one). JPEG bytes go to the VLM untouched unless a size limit asks for a resize.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from data_schemas.episode import Episode
from data_schemas.errors import EpisodeError
from data_schemas.tasks import Task
from labeler.schedule import query_times
from labeler.vlm.base import ImagePart, VlmRequest


@dataclass(frozen=True)
class EpisodePlan:
    """The queries of one episode.

    `times_ns`: query times, ns; `steps`: step index per query; `requests`: one per query.
    `frames_decoded` counts distinct frames fetched (each once, shared by neighbours).
    """

    cameras: tuple[str, ...]
    times_ns: tuple[int, ...]
    steps: tuple[int, ...]
    requests: tuple[VlmRequest, ...]
    frames_fetched: int

    @property
    def n_images(self) -> int:
        return sum(len(r.images) for r in self.requests)


def build_request(
    task: Task,
    cameras: Sequence[str],
    t_ns: int,
    current: Mapping[str, tuple[bytes, int]],
    previous: Mapping[str, tuple[bytes, int]] | None,
    episode_key: str,
) -> VlmRequest:
    """The request for one query: per camera, the previous query's frame (when the task shows
    it and there is one) then the current frame, each captioned, plus the task's prompt.

    `current`/`previous`: camera -> (JPEG bytes, frame log time ns). Offline labeling and
    online detection in `bpp-eval` both build their requests here.
    """
    parts: list[ImagePart] = []
    for c in cameras:
        if task.use_previous and previous is not None:
            jpg, ft = previous[c]
            parts.append(ImagePart(c, "previous", jpg, ft))
        jpg, ft = current[c]
        parts.append(ImagePart(c, "current", jpg, ft))
    return VlmRequest(task.full_prompt, tuple(parts), episode_key, t_ns)


def schedule_for(episode: Episode, cameras: Sequence[str], rate_hz: float) -> list[int]:
    """Query times from the first moment every selected camera has a frame to the end."""
    firsts = [int(episode.topics[c].times_ns[0]) for c in cameras]
    return query_times(max(firsts), episode.end_ns, rate_hz)


def plan_episode(
    episode: Episode,
    task: Task,
    episode_key: str,
    rate_hz: float,
    camera_override: Sequence[str] = (),
    max_image_side: int | None = None,
    fetch_images: bool = True,
) -> EpisodePlan:
    """Build the requests for `episode`. Raises `EpisodeError` for unreadable input.

    With `fetch_images=False` (dry runs), requests carry empty JPEG bytes.
    """
    cameras = tuple(episode.select_cameras(task.cameras, camera_override))
    times = schedule_for(episode, cameras, rate_hz)
    if not times:
        raise EpisodeError(
            f"{episode.path}: no query time: the cameras start after the episode "
            "ends; record a longer episode"
        )
    steps = tuple(episode.step_at(t) for t in times)
    # frame log time per camera per query (never None: queries start once every camera has one)
    frame_t = {c: [episode.frame_time_at(c, t) for t in times] for c in cameras}
    jpegs: dict[str, dict[int, bytes]] = {}
    fetched = 0
    for c in cameras:
        needed = sorted({t for t in frame_t[c] if t is not None})
        if fetch_images:
            frames = episode.frames(c, needed)
            jpegs[c] = {t: f.jpeg(max_side=max_image_side) for t, f in frames.items()}
        else:
            jpegs[c] = dict.fromkeys(needed, b"")
        fetched += len(needed)

    def frame(c: str, k: int) -> tuple[bytes, int]:
        ft = frame_t[c][k]
        if ft is None:
            raise EpisodeError(f"{episode.path}: {c} has no frame at query time {times[k]}")
        return jpegs[c][ft], ft

    requests = [
        build_request(
            task,
            cameras,
            t,
            {c: frame(c, k) for c in cameras},
            {c: frame(c, k - 1) for c in cameras} if k > 0 else None,
            episode_key,
        )
        for k, t in enumerate(times)
    ]
    return EpisodePlan(cameras, tuple(times), steps, tuple(requests), fetched)
