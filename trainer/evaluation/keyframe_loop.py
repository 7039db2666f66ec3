"""One episode's online keyframes, as a control loop sees them: shared by the closed-loop
evaluator (`trainer.evaluation.rollout`) and the robot runtime (`trainer.evaluation.runtime`).

At each control tick `tick(t_ns, ...)`:
1. if query k is due (time k / rate), the detector is asked about the current frames and
   the ground-truth signals latched since the previous query (the stub's input);
2. answers are handed to `detector.OnlineKeyframes` in query order and released once their
   latency has passed; released answers give the rising-edge keyframes;
3. a keyframe's images are the policy frames of its query time (`keyframe_images`).

Two ways to ask:
- inline (`worker=None`, the evaluator): `detector.ask` returns at once and the answer is
  released `latency_s` later on the episode clock, which stands still while a VLM answers;
- in the background (a `DetectorWorker`, the runtime): `tick` never waits; an answer is
  released at the first tick after it has landed *and* its reported latency has passed on
  the caller's clock (so a real VLM's wall-clock latency is the latency the policy lives
  with, and a stub's configured latency is still honoured).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from labeler.schedule import NS_PER_S
from trainer.evaluation.detector_worker import DetectorWorker
from trainer.evaluation.online_detectors import (
    DetectedKeyframe,
    Detector,
    DetectorAnswer,
    DetectorQuery,
    OnlineKeyframes,
    next_query_due,
)


def latch(held: Mapping[str, bool], signals: Mapping[str, bool]) -> dict[str, bool]:
    """Signals OR-ed since the last query: an event that began and ended between two
    queries is still reported at the next one, as a VLM shown the previous and current
    frames sees it. Without the latch a 2 Hz stub missed the policy's own short presses
    (1.15 keyframes per 4-press episode on variable_password)."""
    return {k: bool(v) or held.get(k, False) for k, v in signals.items()}


class KeyframeLoop:
    """The query schedule, the answers and the keyframes of one episode.

    `detector`: asked inline when `worker` is None, else `worker` asks it (the caller
    starts the worker's episode). `rate_hz`: queries per second. `cap`: keep the first
    `cap` keyframes (None: all).
    """

    def __init__(
        self,
        detector: Detector | None,
        rate_hz: float,
        cap: int | None = None,
        worker: DetectorWorker | None = None,
    ) -> None:
        if rate_hz <= 0:
            raise ValueError(f"detector rate must be positive, got {rate_hz} Hz")
        self.detector, self.worker, self.rate_hz = detector, worker, rate_hz
        self.tracker = OnlineKeyframes(cap=cap)
        #: Query times asked so far, ns (answered or not).
        self.asked_ns: list[int] = []
        #: The policy frames of each query (camera -> (H, W, 3) uint8) that could still
        #: become a keyframe: a released answer's edges never change, so a released query's
        #: frames are dropped once its keyframes are taken (an hour at 2 Hz would otherwise
        #: keep 7,200 frame sets).
        self.query_images: dict[int, dict[str, np.ndarray]] = {}
        self._last_images: dict[str, np.ndarray] | None = None
        #: The images of each keyframe detected so far, oldest first.
        self.keyframe_images: list[dict[str, np.ndarray]] = []
        self._latched: dict[str, bool] = {}
        self._landed: dict[int, DetectorAnswer] = {}

    @property
    def keyframes(self) -> list[DetectedKeyframe]:
        return self.tracker.keyframes

    @property
    def pending(self) -> int:
        """Queries asked whose answers are not in the tracker yet."""
        return len(self.asked_ns) - len(self.tracker.query_ns)

    def tick(
        self,
        t_ns: int,
        images: Mapping[str, np.ndarray],
        policy_images: Mapping[str, np.ndarray],
        signals: Mapping[str, bool] | None = None,
    ) -> list[DetectedKeyframe]:
        """Advance to `t_ns` (ns since the episode start, not decreasing): ask a due query
        about `images` (camera -> (H, W, 3) uint8 as the cameras gave them; the detector
        encodes its own JPEGs), remember `policy_images` as its keyframe images, and
        return the keyframes that became known at this tick."""
        self._latched = latch(self._latched, signals or {})
        asks = self.detector is not None or self.worker is not None
        if asks and next_query_due(t_ns, len(self.asked_ns), self.rate_hz):
            self._ask(t_ns, images, policy_images)
        if self.worker is not None:
            self._collect(t_ns)
        new = self.tracker.advance(t_ns)
        self.keyframe_images.extend(self.query_images[k.query] for k in new)
        released = self.tracker.n_released
        for k in [k for k in self.query_images if k < released]:  # a few unreleased at most
            del self.query_images[k]
        return new

    def _ask(
        self, t_ns: int, images: Mapping[str, np.ndarray], policy_images: Mapping[str, np.ndarray]
    ) -> None:
        query = DetectorQuery(t_ns, images, self._last_images, self._latched)
        self._latched = {}
        self._last_images = dict(policy_images)
        self.query_images[len(self.asked_ns)] = self._last_images
        self.asked_ns.append(t_ns)
        if self.worker is not None:
            self.worker.submit(len(self.asked_ns) - 1, query)
        else:
            assert self.detector is not None
            self.tracker.add(t_ns, self.detector.ask(query))

    def _collect(self, now_ns: int) -> None:
        """Hand landed answers to the tracker in query order (an edge at query k needs
        the answer at k - 1); each is usable no earlier than now."""
        assert self.worker is not None
        for index, answer in self.worker.arrived():
            self._landed[index] = answer
        k = len(self.tracker.query_ns)
        while k in self._landed:
            answer = self._landed.pop(k)
            seen_s = (now_ns - self.asked_ns[k]) / NS_PER_S
            waited = dataclasses.replace(answer, latency_s=max(answer.latency_s, seen_s))
            self.tracker.add(self.asked_ns[k], waited)
            k += 1
