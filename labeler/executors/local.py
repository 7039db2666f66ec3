"""`--executor local` (the default): the engine in this process, one asyncio loop, a
progress bar on a terminal (progress lines in a log file), and SIGINT/SIGTERM as a clean
stop."""

from __future__ import annotations

import asyncio
import contextlib
import signal
from collections.abc import Iterator

from data_schemas.progress import Progress
from labeler.engine import Labeler
from labeler.errors import RunStopped
from labeler.executors.base import Executed, ExecutorJob, Items
from labeler.executors.gate import LocalGate
from labeler.records import EpisodeResult


def execute(job: ExecutorJob, items: Items) -> Executed:
    """Label `items` here; the backend is closed at the end (the cache is the caller's)."""
    return asyncio.run(_execute(job, items))


async def _execute(job: ExecutorJob, items: Items) -> Executed:
    cfg = job.plan.cfg
    # A bar on a terminal; in a log file a line per ~5% of the queries planned so far (the
    # total grows as episodes are planned, a few at a time), before the summary table.
    bar = Progress("bpp-label", 0, "query", every=1, quiet=job.plan.quiet)

    def planned(n: int) -> None:
        bar.grow(n)
        bar.every = max(1, bar.total // 20)

    gate = LocalGate(cfg.concurrency, cfg.rpm, job.quota)
    labeler = Labeler(
        cfg, job.backend, job.cache, on_query=bar.update, on_planned=planned, gate=gate
    )
    results: list[EpisodeResult] = []
    got: list[int] = []  # the signal that interrupted the run
    with _signals_stop(labeler, got):
        try:
            results = await labeler.run(items)
        except RunStopped as e:
            return Executed(fatal=str(e))
        except asyncio.CancelledError:  # a second signal: stop at once
            if not got:
                raise
        finally:
            bar.close()
            await job.backend.aclose()
    return Executed(
        tuple(results),
        labeler.stats.requests,
        labeler.stats.retries,
        stopped=labeler.stopped,
        server_unreachable=labeler.server_unreachable,
        interrupted=got[0] if got else None,
    )


@contextlib.contextmanager
def _signals_stop(labeler: Labeler, got: list[int]) -> Iterator[None]:
    """SIGINT/SIGTERM stop `labeler` (nothing more is sent, what was answered is written);
    a second one cancels the run at once. The signal number is appended to `got`. The
    SIGTERM handler in place before (the CLI's) is put back after."""
    loop = asyncio.get_running_loop()
    task = asyncio.current_task()
    previous_term = signal.getsignal(signal.SIGTERM)

    def on_signal(signum: int) -> None:
        if not got:
            got.append(signum)
            labeler.stop(f"interrupted by {signal.Signals(signum).name}", interrupted=True)
        elif task is not None:
            task.cancel()

    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        try:
            loop.add_signal_handler(sig, on_signal, sig)
            installed.append(sig)
        except (NotImplementedError, RuntimeError, ValueError):  # not the main thread
            pass
    try:
        yield
    finally:
        for sig in installed:
            loop.remove_signal_handler(sig)
        if signal.SIGTERM in installed and previous_term is not None:
            signal.signal(signal.SIGTERM, previous_term)
