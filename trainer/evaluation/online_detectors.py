"""Online keyframe detection for closed-loop evaluation: detectors and the in-loop tracker.

A detector answers one yes/no query about the observation at a query time, as offline
labeling does (`labeler/`): queries run at the task's rate, each answer becomes available
`latency` seconds after its query time (on the sim clock), and keyframes are the rising
edges of the answers (`labeler.schedule.rising_edges`; `unknown` holds the previous value).
Answers are released in query order: an answer that arrives before its predecessor waits
for it, since an edge at query k needs the answer at k - 1.

Detectors are a Protocol with an explicit registry (`DETECTORS`, `make_detector`):

- `stub`: the ground-truth signal in `Observation.signals` at the query time, flipped with
  probability `fpr` (truth NO) or `fnr` (truth YES); the noise depends only on (seed,
  episode seed, query time), so a rollout never depends on call order. Latency is fixed.
- `vlm`: a labeler VLM backend asked through its `ask()` with the request offline labeling
  builds (task prompt, previous/current JPEG per selected camera, captioned); the latency is
  the measured wall time of the call plus any extra latency configured.
"""

from __future__ import annotations

import asyncio
import dataclasses
import hashlib
import random
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from data_schemas.episode import match_cameras
from data_schemas.errors import BppError
from data_schemas.images import ImageFrame, encode_jpeg
from data_schemas.sidecar import Answer
from data_schemas.tasks import Task
from labeler.plan import build_request
from labeler.schedule import NS_PER_S, rising_edges

# defined apart so that bpp-eval --help lists them without this module's imports
from trainer.evaluation.eval_choices import DETECTOR_NAMES as DETECTOR_NAMES
from trainer.evaluation.eval_choices import DetectorName as DetectorName

if TYPE_CHECKING:
    from labeler.vlm.base import BackendConfig, VlmRequest

#: JPEG quality of frames sent to a VLM (what sim.record writes, so online = offline bytes).
VLM_JPEG_QUALITY = 90


#: The settings of the `vlm` detector only (left out of a stub detector's eval.json).
VLM_ONLY = ("vlm", "model", "base_url", "max_image_side", "media_resolution", "reasoning_effort")


class DetectorError(BppError):
    """The detector cannot run (bad settings, unreachable backend, missing signal)."""


@dataclass(frozen=True)
class DetectorSettings:
    """What `bpp-eval` was told about the detector (recorded in eval.json)."""

    name: DetectorName = "stub"
    #: Stub: probability of YES when the truth is NO / of NO when the truth is YES.
    fpr: float = 0.0
    fnr: float = 0.0
    #: Seconds from a query to its answer (stub); extra seconds on top of the measured
    #: latency (vlm). None: the run's training latency Delta (`bpp-eval` resolves it).
    latency_s: float | None = None
    seed: int = 0
    #: vlm: labeler backend name (gemini, openai, ...), then the backend's settings
    #: (`backend_config`): model, server URL, image side (px), media resolution and
    #: reasoning effort, as bpp-eval's backend flags gave them (None: the backend's own).
    vlm: str = "openai"
    model: str = ""
    base_url: str | None = None
    max_image_side: int | None = None
    media_resolution: str | None = None
    reasoning_effort: str | None = None
    timeout_s: float = 60.0
    #: vlm: re-asks with the strict instruction after an unparseable reply.
    reasks: int = 2

    @property
    def delay_s(self) -> float:
        """The configured latency, s (0 while unresolved)."""
        return self.latency_s if self.latency_s is not None else 0.0

    def with_run_latency(self, run_latency_s: float) -> DetectorSettings:
        """These settings with an unset latency taken from the run's training Delta."""
        if self.latency_s is not None:
            return self
        return dataclasses.replace(self, latency_s=run_latency_s)

    def backend_config(self) -> BackendConfig:
        """The labeler backend's settings, whole (`configured` adds the key and the task)."""
        from labeler.vlm.base import BackendConfig

        return BackendConfig(
            model=self.model,
            base_url=self.base_url,
            max_image_side=self.max_image_side,
            media_resolution=self.media_resolution,
            reasoning_effort=self.reasoning_effort,
        )

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        if self.name == "stub":
            for k in (*VLM_ONLY, "timeout_s", "reasks"):
                d.pop(k)
        return d


@dataclass(frozen=True)
class DetectorQuery:
    """One query at `t_ns` (ns, episode clock).

    `images`: camera topic -> `(H, W, 3) uint8` current frames; `previous`: the frames of the
    previous query (None at the first query); `signals`: the env's ground-truth signals.
    """

    t_ns: int
    images: Mapping[str, np.ndarray]
    previous: Mapping[str, np.ndarray] | None
    signals: Mapping[str, bool]


@dataclass(frozen=True)
class DetectorAnswer:
    """An answer and how long it took, s (sim-clock delay until the policy may use it)."""

    answer: Answer
    latency_s: float
    raw: str = ""


class Detector(Protocol):
    """An online keyframe detector."""

    name: str

    def start_episode(self, episode_seed: int) -> None:
        """Called at each episode start (seeds the stub's noise)."""
        ...

    def ask(self, query: DetectorQuery) -> DetectorAnswer: ...

    def close(self) -> None: ...


@runtime_checkable
class ConcurrentDetector(Protocol):
    """A detector whose queries can be in flight together (`VlmDetector`): `request` is
    built in query order, then `answer` is awaited on `loop`. Others are asked one at a
    time."""

    @property
    def loop(self) -> asyncio.AbstractEventLoop: ...

    def request(self, query: DetectorQuery) -> VlmRequest: ...

    async def answer(self, request: VlmRequest) -> DetectorAnswer: ...


def flip_u(seed: int, episode_seed: int, t_ns: int) -> float:
    """A uniform [0, 1) number fixed by (seed, episode seed, query time)."""
    h = hashlib.sha256(f"{seed}:{episode_seed}:{t_ns}".encode()).digest()
    return random.Random(h).random()


class StubDetector:
    """Ground truth from the env with seeded false positives/negatives and a fixed latency."""

    name = "stub"

    def __init__(self, settings: DetectorSettings, task: Task) -> None:
        for what, p in (("--detector-fpr", settings.fpr), ("--detector-fnr", settings.fnr)):
            if not 0.0 <= p <= 1.0:
                raise DetectorError(f"{what} must be within [0, 1], got {p}")
        if settings.delay_s < 0:
            raise DetectorError(f"--detector-latency must not be negative, got {settings.delay_s}")
        if not task.signal:
            raise DetectorError(
                f"task {task.name} has no ground-truth signal for the stub detector; "
                "use --detector vlm"
            )
        self.settings = settings
        self.signal = task.signal
        self._episode_seed = 0

    def start_episode(self, episode_seed: int) -> None:
        self._episode_seed = episode_seed

    def ask(self, query: DetectorQuery) -> DetectorAnswer:
        if self.signal not in query.signals:
            raise DetectorError(
                f"the env reports no signal {self.signal!r} (has {sorted(query.signals)})"
            )
        truth = bool(query.signals[self.signal])
        s = self.settings
        u = flip_u(s.seed, self._episode_seed, query.t_ns)
        flip = u < (s.fnr if truth else s.fpr)
        yes = truth != flip
        return DetectorAnswer("yes" if yes else "no", s.delay_s, "YES" if yes else "NO")

    def close(self) -> None:
        pass


def select_topics(topics: Sequence[str], selectors: Sequence[str]) -> list[str]:
    """Topics containing one of `selectors` (as `Episode.select_cameras` picks for a task)."""
    chosen = match_cameras(topics, selectors)
    if not chosen:
        raise DetectorError(
            f"no camera matches the task's selectors {list(selectors)}; cameras: "
            f"{', '.join(topics)}"
        )
    return chosen


class VlmDetector:
    """A labeler VLM backend asked synchronously (the sim waits; the sim clock does not).

    Each answer arrives `measured wall latency + settings.latency_s` after its query time.
    Unreachable or failing backends give `unknown` (holds the previous value); an
    authentication error stops the evaluation.
    """

    name = "vlm"

    def __init__(self, settings: DetectorSettings, task: Task) -> None:
        from labeler.vlm import capabilities, configured, make_backend

        if not capabilities(settings.vlm).reads_images:
            raise DetectorError(
                f"--vlm {settings.vlm} answers from recorded episodes, not from live frames; "
                "use --detector stub for ground-truth detection in the sim"
            )
        try:
            backend_cfg = configured(settings.vlm, settings.backend_config(), task)
            self.backend = make_backend(settings.vlm, backend_cfg)
        except KeyError as e:
            raise DetectorError(str(e.args[0])) from None
        except (ValueError, BppError) as e:  # e.g. no --model for an OpenAI-compatible server
            raise DetectorError(str(e)) from None
        self.settings = settings
        self.task = task
        self._loop = asyncio.new_event_loop()
        self._episode_key = "eval:0"
        self._cameras: list[str] | None = None
        self._prev: dict[str, tuple[bytes, int]] | None = None

    def start_episode(self, episode_seed: int) -> None:
        self._episode_key = f"eval:{episode_seed}"
        self._prev = None

    def _jpegs(self, images: Mapping[str, np.ndarray], t_ns: int) -> dict[str, tuple[bytes, int]]:
        if self._cameras is None:
            self._cameras = select_topics(list(images), self.task.cameras)
        side = self.settings.max_image_side
        out = {}
        for c in self._cameras:
            jpeg = encode_jpeg(images[c], VLM_JPEG_QUALITY)
            if side is not None:  # shrunk as labeling shrinks recorded JPEG (`ImageFrame.jpeg`)
                jpeg = ImageFrame(t_ns, "jpeg", jpeg).jpeg(side, VLM_JPEG_QUALITY)
            out[c] = (jpeg, t_ns)
        return out

    @property
    def loop(self) -> asyncio.AbstractEventLoop:
        """The loop the backend's client lives on (`answer` must run on it)."""
        return self._loop

    def ask(self, query: DetectorQuery) -> DetectorAnswer:
        return self._loop.run_until_complete(self.answer(self.request(query)))

    def request(self, query: DetectorQuery) -> VlmRequest:
        """The request for `query` (its JPEGs and the previous query's); call in query
        order, since each request shows the frames of the one before."""
        cur = self._jpegs(query.images, query.t_ns)
        assert self._cameras is not None
        request = build_request(
            self.task, self._cameras, query.t_ns, cur, self._prev, self._episode_key
        )
        self._prev = cur
        return request

    async def answer(self, request: VlmRequest) -> DetectorAnswer:
        """Ask the backend (re-asking unparseable replies); the latency is the measured
        wall time plus `settings.latency_s`. Several may be awaited at once on `loop`."""
        from labeler.parse import parse_answer
        from labeler.vlm.base import AuthError, VlmError

        t0 = time.monotonic()
        text = ""
        s = self.settings
        answer: Answer = "unknown"
        for attempt in range(s.reasks + 1):
            req = dataclasses.replace(request, strict=attempt > 0)
            try:
                reply = await asyncio.wait_for(
                    self.backend.ask(req, s.timeout_s), s.timeout_s + 5.0
                )
            except AuthError as e:
                raise DetectorError(f"{s.vlm}: {e}") from None
            except (VlmError, TimeoutError, OSError) as e:
                text = f"error: {e}"
                break
            text = reply.text
            verdict = parse_answer(text)
            if verdict is not None:
                answer = verdict
                break
        latency = time.monotonic() - t0 + s.delay_s
        return DetectorAnswer(answer, latency, text[:200])

    def close(self) -> None:
        if not self._loop.is_closed():
            self._loop.run_until_complete(self.backend.aclose())
            self._loop.close()


DETECTORS: dict[str, Callable[[DetectorSettings, Task], Detector]] = {
    "stub": StubDetector,
    "vlm": VlmDetector,
}


def make_detector(settings: DetectorSettings, task: Task) -> Detector:
    """The detector `settings.name` for `task`. Raises `DetectorError`."""
    try:
        factory = DETECTORS[settings.name]
    except KeyError:
        raise DetectorError(
            f"unknown detector {settings.name!r}; known: {', '.join(DETECTORS)}"
        ) from None
    return factory(settings, task)


# ----------------------------------------------------------------------------- tracking


def next_query_due(t_ns: int, k: int, rate_hz: float) -> bool:
    """Whether query `k` (time round(k / rate) s) is due at sim time `t_ns`, ns."""
    return t_ns >= round(k * NS_PER_S / rate_hz)


def release_times(query_ns: Sequence[int], latencies_s: Sequence[float]) -> list[int]:
    """When each answer may be used, ns: query time + latency, but never before the
    previous answer (answers are released in query order)."""
    out: list[int] = []
    prev = -(2**62)
    for t, lat in zip(query_ns, latencies_s, strict=True):
        r = max(t + round(lat * NS_PER_S), prev)
        out.append(r)
        prev = r
    return out


@dataclass(frozen=True)
class DetectedKeyframe:
    """A keyframe found online: query index, query time and when the policy first saw it, ns."""

    query: int
    t_ns: int
    detected_ns: int


@dataclass
class OnlineKeyframes:
    """The in-loop keyframe state of one episode: queries asked, answers released, edges.

    `add()` records a query's answer and latency; `advance(now_ns)` releases the answers
    available at `now_ns` and returns the keyframes that became known.
    """

    cap: int | None = None
    query_ns: list[int] = field(default_factory=list)
    answers: list[Answer] = field(default_factory=list)
    latencies_s: list[float] = field(default_factory=list)
    released_ns: list[int] = field(default_factory=list)
    keyframes: list[DetectedKeyframe] = field(default_factory=list)
    n_released: int = 0

    def add(self, t_ns: int, answer: DetectorAnswer) -> None:
        if self.query_ns and t_ns <= self.query_ns[-1]:
            raise ValueError("query times must increase")
        prev = self.released_ns[-1] if self.released_ns else -(2**62)
        self.query_ns.append(t_ns)
        self.answers.append(answer.answer)
        self.latencies_s.append(answer.latency_s)
        self.released_ns.append(max(t_ns + round(answer.latency_s * NS_PER_S), prev))

    def advance(self, now_ns: int) -> list[DetectedKeyframe]:
        n = self.n_released
        while n < len(self.answers) and self.released_ns[n] <= now_ns:
            n += 1
        if n == self.n_released:
            return []
        self.n_released = n
        # Edges of a prefix never change as answers are appended, so only new ones appear.
        edges = rising_edges(self.answers[:n], self.cap)
        new = [DetectedKeyframe(k, self.query_ns[k], now_ns) for k in edges[len(self.keyframes) :]]
        self.keyframes.extend(new)
        return new
