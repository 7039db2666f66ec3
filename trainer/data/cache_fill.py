"""Fill the frame cache for many episodes in parallel worker processes before a run loads them.

A cold cache is decode-bound (every frame of every selected camera, one episode after
another), so `bpp-train --num-workers N` decodes N episodes at once, each in its own process
with one decoder thread. Only episodes with a camera missing from the cache are sent to the
workers; the run then loads every episode as before and finds its frames cached. A worker
that cannot read an episode returns nothing for it: the serial load that follows reports
the episode's error in the usual words and skips it, so there is one place that words
errors and skipping.

Workers are started with `spawn`, not `fork`: the training process may already hold torch's
thread pools, which a forked child inherits locked.
"""

from __future__ import annotations

import multiprocessing
import sys
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path

from data_schemas.errors import BppError
from data_schemas.hashing import episode_sha256
from data_schemas.progress import Progress
from data_schemas.readers import open_episode
from data_schemas.readers.lerobot_video import set_decoder_threads
from trainer.data.frame_cache import cached_frames, is_cached

#: Episodes needing decoding at which a serial build prints how to parallelise it.
HINT_AT = 10


def fill_one(path: Path, sha256: str, cameras: tuple[str, ...], size: int, cache_dir: Path) -> int:
    """Decode `cameras` of one episode into the cache (a worker's job); the frames decoded,
    or -1 when the episode cannot be read (the serial load words why)."""
    try:
        with open_episode(path) as ep:
            return sum(
                got.frames.shape[0] if got.built else 0
                for got in (cached_frames(ep, sha256, c, size, cache_dir) for c in cameras)
            )
    except (BppError, OSError, ValueError):
        return -1


def _worker_init() -> None:
    # One decoder/resize thread per process: N processes on N cores, not N x cores threads.
    import cv2

    cv2.setNumThreads(1)
    set_decoder_threads(1)


@dataclass(frozen=True)
class Prefill:
    """`shas`: each readable episode's sha256 (so the load that follows does not hash it
    again); `decoded`: the episodes the workers decoded."""

    shas: dict[Path, str]
    decoded: int


def hashes(paths: Sequence[Path]) -> dict[Path, str]:
    """The sha256 of each readable episode of `paths` (an unreadable one is left out: the
    serial load reports it)."""
    out = {}
    for p in paths:
        try:
            out[p] = episode_sha256(p)
        except (BppError, OSError):
            continue
    return out


def fill(
    paths: Sequence[Path],
    cameras: tuple[str, ...],
    size: int,
    cache_dir: Path,
    workers: int,
    prog: str = "bpp-train",
    quiet: bool = False,
) -> Prefill:
    """Decode every episode of `paths` whose `cameras` are not all cached at `size`,
    `workers` at a time (below 2: none here, the serial load decodes them, and a line says
    how to parallelise when many need it). Prints a progress line every ~5% (a bar on a
    terminal) with the frames decoded per second."""
    shas = hashes(paths)
    todo = [
        p for p, sha in shas.items() if not all(is_cached(cache_dir, sha, c, size) for c in cameras)
    ]
    if workers < 2 or not todo:
        if len(todo) >= HINT_AT and not quiet:
            print(
                f"{prog}: {len(todo)} episodes to decode into the frame cache in this "
                "process; --num-workers N decodes N at once",
                flush=True,
            )
        return Prefill(shas, 0)
    n = min(workers, len(todo))
    progress = Progress(prog, len(todo), "episode", every=max(1, len(todo) // 20), quiet=quiet)
    progress.report(f"to decode into the frame cache, {n} worker processes")
    frames = decoded = 0
    ctx = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(n, mp_context=ctx, initializer=_worker_init) as pool:
            futures = [pool.submit(fill_one, p, shas[p], cameras, size, cache_dir) for p in todo]
            for fut in as_completed(futures):
                got = fut.result()
                frames, decoded = frames + max(0, got), decoded + (got > 0)
                rate = frames / max(progress.elapsed(), 1e-9)
                progress.update(1, f"decoded ({frames} frames, {rate:.0f} frames/s)")
    except BrokenProcessPool:
        # A worker died (out of memory, a decoder crash): what it cached stays valid, and the
        # load that follows decodes the rest in this process. (CPython 3.11's pool can also
        # hang in its shutdown after a SIGKILL; not tested, as such a test hangs at times.)
        print(
            f"{prog}: a frame-cache worker process died; decoding the rest in this process",
            file=sys.stderr,
            flush=True,
        )
    finally:
        progress.close()
    return Prefill(shas, decoded)
