"""A keyframe detector asked in a background thread, so a control loop never waits for it.

`DetectorWorker(detector)` owns one thread running an asyncio loop. `submit(index, query)`
returns at once; answers come back through `arrived()` (polled by the control loop) in
whatever order they finish, tagged with their query index. A `ConcurrentDetector` (the VLM
detector) has several queries in flight at once, as a remote VLM with 3-5 s latency at
1-2 Hz needs: its requests are built in query order on the worker's loop (each shows the
previous query's frames), then awaited together. Any other detector is asked one query at
a time, in order, on a separate thread of its own (its `ask` may run an event loop).

`start_episode` begins a new episode: answers still in flight for the previous one are
dropped when they land. A detector error (a rejected API key) is raised by the next
`arrived()`, i.e. in the control loop, not lost in the thread.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Awaitable
from concurrent.futures import ThreadPoolExecutor

from trainer.evaluation.online_detectors import (
    ConcurrentDetector,
    Detector,
    DetectorAnswer,
    DetectorQuery,
)

#: Seconds `close` waits for the thread to cancel outstanding queries and stop.
CLOSE_TIMEOUT_S = 10.0


class DetectorWorker:
    """Runs `detector`'s queries off the caller's thread. Thread-safe; close when done."""

    def __init__(self, detector: Detector) -> None:
        self.detector = detector
        self._concurrent = isinstance(detector, ConcurrentDetector)
        self._loop = (
            detector.loop if isinstance(detector, ConcurrentDetector) else asyncio.new_event_loop()
        )
        # Serial detectors run here: in query order, and never inside the worker's running
        # loop (a detector whose ask() runs its own loop would fail there).
        self._serial = ThreadPoolExecutor(1, thread_name_prefix="bpp-detector-ask")
        self._cond = threading.Condition()
        self._episode = 0
        self._done: list[tuple[int, DetectorAnswer]] = []
        self._arrived = 0
        self._in_flight = 0
        self._error: BaseException | None = None
        self._tasks: set[asyncio.Future[None]] = set()
        self._closed = False
        self._thread = threading.Thread(target=self._run, name="bpp-detector", daemon=True)
        self._thread.start()

    # -- caller's side -----------------------------------------------------------------

    def start_episode(self, episode_seed: int) -> None:
        """Forget the previous episode's answers (late ones are dropped) and tell the
        detector (in order with its queries)."""
        with self._cond:
            self._episode += 1
            self._done.clear()
            self._arrived = self._in_flight = 0
        self._loop.call_soon_threadsafe(self._begin, episode_seed)

    def submit(self, index: int, query: DetectorQuery) -> None:
        """Ask `query` (query `index` of this episode) in the background; returns at once."""
        with self._cond:
            if self._closed:
                raise RuntimeError("DetectorWorker is closed")
            self._in_flight += 1
            episode = self._episode
        self._loop.call_soon_threadsafe(self._start, episode, index, query)

    def arrived(self) -> list[tuple[int, DetectorAnswer]]:
        """(query index, answer) for the answers that landed since the last call, in
        arrival order. Raises the detector's error, if it failed."""
        with self._cond:
            if self._error is not None:
                raise self._error
            out, self._done = self._done, []
            return out

    @property
    def in_flight(self) -> int:
        """Queries of this episode submitted and not answered yet."""
        with self._cond:
            return self._in_flight

    def wait(self, answers: int, timeout_s: float) -> bool:
        """Block until `answers` answers of this episode have landed (or the detector
        failed); False after `timeout_s` s. For tests and scripts, never a control loop."""
        with self._cond:
            return self._cond.wait_for(
                lambda: self._arrived >= answers or self._error is not None, timeout_s
            )

    def close(self) -> None:
        """Cancel what is in flight, stop the thread and close the detector."""
        with self._cond:
            if self._closed:
                return
            self._closed = True
        if self._thread.is_alive():
            stop = asyncio.run_coroutine_threadsafe(self._cancel_all(), self._loop)
            try:
                stop.result(CLOSE_TIMEOUT_S)
            finally:
                self._loop.call_soon_threadsafe(self._loop.stop)
                self._thread.join(CLOSE_TIMEOUT_S)
        self._serial.shutdown(wait=True, cancel_futures=True)
        self.detector.close()
        if not self._concurrent and not self._loop.is_closed():
            self._loop.close()

    # -- worker thread -----------------------------------------------------------------

    def _run(self) -> None:
        asyncio.set_event_loop(self._loop)
        self._loop.run_forever()

    def _begin(self, episode_seed: int) -> None:
        if self._concurrent:
            self.detector.start_episode(episode_seed)
        else:
            self._track(self._loop.run_in_executor(self._serial, self._begin_serial, episode_seed))

    def _begin_serial(self, episode_seed: int) -> None:
        self.detector.start_episode(episode_seed)

    def _start(self, episode: int, index: int, query: DetectorQuery) -> None:
        """On the loop, in submission order: build the request now, await its answer."""
        try:
            if isinstance(self.detector, ConcurrentDetector):
                answer: Awaitable[DetectorAnswer] = self.detector.answer(
                    self.detector.request(query)
                )
            else:
                answer = self._loop.run_in_executor(self._serial, self.detector.ask, query)
        except Exception as e:
            self._fail(e)
            return
        self._track(self._loop.create_task(self._finish(episode, index, answer)))

    def _track(self, fut: asyncio.Future[None]) -> None:
        self._tasks.add(fut)
        fut.add_done_callback(self._tasks.discard)

    async def _finish(self, episode: int, index: int, answer: Awaitable[DetectorAnswer]) -> None:
        try:
            got = await answer
        except asyncio.CancelledError:
            raise
        except Exception as e:
            self._fail(e)
            return
        with self._cond:
            if episode != self._episode:
                return  # an answer about an episode that has ended
            self._done.append((index, got))
            self._arrived += 1
            self._in_flight -= 1
            self._cond.notify_all()

    def _fail(self, e: BaseException) -> None:
        with self._cond:
            self._error = self._error or e
            self._cond.notify_all()

    async def _cancel_all(self) -> None:
        tasks = [t for t in self._tasks if not t.done()]
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
