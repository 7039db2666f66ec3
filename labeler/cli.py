"""`bpp-label`: label episodes with VLM keyframes and write sidecars.

Exit status: 0 every episode labeled completely (or up to date); 1 some episode failed, is
incomplete or conflicted (the others are still written), or the run was stopped; 2 usage error;
130/143 interrupted by SIGINT/SIGTERM (one line and the summary of what was done; what was
answered is written, and the same command goes on from there).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import signal
import sys
import textwrap
import threading
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import TYPE_CHECKING

from data_schemas.cli_flags import add_flags, command_parser, from_namespace, range_problem
from data_schemas.errors import BppError
from data_schemas.tasks import BUILTIN_TASKS, get_task
from labeler.cache import default_cache_path
from labeler.flags import LabelFlags
from labeler.report import printable, usage_error
from labeler.vlm import backend_names

# The episode readers, the engine and the backends are imported once the flags are parsed:
# `bpp-label --help` answers at once.
if TYPE_CHECKING:
    from labeler.run import RunPlan

PROG = "bpp-label"
USAGE = """%(prog)s [-h] [--version] PATH [PATH ...] --task TASK [options]
       %(prog)s export PATH [PATH ...] --task TASK --to {lerobot,mcap} --dest DIR
       %(prog)s score PATH [PATH ...] --task TASK [--against {reviewed,ground-truth}]"""


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        PROG,
        usage=USAGE,
        raw=True,
        epilog="subcommands (each has --help):\n"
        "  export  write the keyframes into LeRobot dataset or MCAP copies\n"
        "  score   score detector keyframes against reviewed labels or sim ground truth\n\n"
        "built-in tasks:\n  "
        + "\n  ".join(textwrap.wrap(", ".join(sorted(BUILTIN_TASKS)), 76))
        + "\n\nexit status: 0 all labeled, 1 some episode failed or is incomplete, 2 usage,\n"
        "130/143 interrupted (run the same command again to go on)",
        description="Query a VLM at a fixed rate over recorded episodes and write keyframe\n"
        "sidecars (<episode>.<task>.keyframes.json).",
    )
    fill = {"backends": " | ".join(backend_names()), "cache": str(default_cache_path())}
    add_flags(p, LabelFlags, fill=fill)
    return p


class _Usage(Exception):
    """A flag, task or backend that cannot work: one line, exit status 2."""


def plan_run(f: LabelFlags) -> RunPlan:
    """The run the flags ask for, with its backend built. Raises `_Usage` naming the fix
    before anything is read or sent."""
    from labeler.guards import check_flags
    from labeler.run import RunPlan
    from labeler.vlm import make_backend
    from labeler.vlm.pricing import RunCost

    if not f.task and not f.task_file:
        raise _Usage("--task is required (or --task-file)")
    try:
        task = get_task(f.task, f.task_file)
    except BppError as e:
        raise _Usage(str(e)) from None
    problem = range_problem(LabelFlags, f) or check_flags(f)
    if problem is not None:
        raise _Usage(problem)
    if f.executor == "ray":
        try:
            import ray  # noqa: F401
        except ImportError:
            raise _Usage("--executor ray needs Ray: pip install 'bpp[scale]'") from None
    backend_cfg = f.backend_config(task)
    try:
        backend = make_backend(f.vlm, backend_cfg)
    except (KeyError, ValueError, BppError) as e:
        raise _Usage(str(e).strip("'\"")) from None
    cache_path = None
    if not f.no_cache and backend.cacheable:
        cache_path = f.cache or default_cache_path()
    elif f.batch:
        raise _Usage("--batch keeps its answers in the response cache; drop --no-cache")
    # Only a plain local run prints the cost line (the quota, batch and Ray paths never have).
    scaled = f.executor != "local" or f.batch or f.rpd is not None or f.spread_days
    cost = None
    if not scaled:
        cost = RunCost(
            f.vlm,
            backend.model,
            f.media_resolution,
            f.reasoning_effort,
            task.full_prompt,
            price_in=f.price_in,
            price_out=f.price_out,
        )
    return RunPlan(
        f.label_config(task),
        f.vlm,
        backend_cfg,
        backend,
        executor=f.executor,
        cache_path=cache_path,
        rpd=f.rpd,
        quota_path=cache_path or f.cache or default_cache_path(),
        spread_days=f.spread_days,
        batch=f.batch,
        poll_s=f.poll_interval,
        ray_address=f.ray_address,
        quiet=f.quiet,
        cost=cost,
    )


class _Terminated(BaseException):
    """SIGTERM arrived outside the labeling loop (which handles it itself)."""


def _on_sigterm(_signum: int, _frame: FrameType | None) -> None:
    raise _Terminated


@contextlib.contextmanager
def _sigterm_raises() -> Iterator[None]:
    """SIGTERM raises `_Terminated` (instead of a silent death) while the CLI runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGTERM, _on_sigterm)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


#: `bpp-label SUBCOMMAND ...`: other jobs on labeled episodes, each a module with `main(argv)`.
SUBCOMMANDS: dict[str, str] = {
    "export": "labeler.export_cli",
    "score": "labeler.score_cli",
}


def main(argv: Sequence[str] | None = None) -> int:
    try:
        with _sigterm_raises():
            return _main(argv)
    except BrokenPipeError:  # `bpp-label ... | head`: the reader left; say nothing more
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except (KeyboardInterrupt, _Terminated) as e:
        sig = signal.SIGTERM if isinstance(e, _Terminated) else signal.SIGINT
        print(
            f"bpp-label: interrupted by {sig.name}; finished sidecars and cached answers are "
            "kept; run the same command again to go on",
            file=sys.stderr,
        )
        return 128 + sig


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SUBCOMMANDS:
        import importlib

        module = importlib.import_module(SUBCOMMANDS[argv[0]])
        return int(module.main(argv[1:]))
    flags = from_namespace(LabelFlags, build_parser().parse_args(argv))
    from data_schemas.readers import discover_items
    from labeler.errors import CacheError
    from labeler.guards import dangling_episode_links, shared_sidecars
    from labeler.run import report, run

    _logging(flags.verbose)
    try:
        plan = plan_run(flags)
    except _Usage as e:
        return usage_error(PROG, str(e))
    found = discover_items(flags.paths)  # a folder that cannot be searched is one line
    # Two episodes never share a sidecar (same-named roots under --out): one line each.
    items, clashes = shared_sidecars(found.episodes, plan.cfg.task.name, flags.out)
    errors: list[str] = [*found.problems, *clashes]
    errors += [msg for p in flags.paths for msg in dangling_episode_links(p)]
    for msg in errors:
        print(f"error: {printable(msg)}", file=sys.stderr)
    if not items:
        print("bpp-label: no episodes found", file=sys.stderr)
        return 1
    try:
        outcome = run(plan, items)
    except CacheError as e:  # checked (read and write) before anything is sent
        return usage_error(PROG, str(e))
    return report(plan, outcome, items, bool(errors))


def _logging(verbose: bool) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.WARNING,
        format="%(levelname)s %(name)s: %(message)s",
    )
    for noisy in ("httpx", "httpcore", "openai", "google_genai"):
        if not verbose:
            logging.getLogger(noisy).setLevel(logging.WARNING)


if __name__ == "__main__":
    sys.exit(main())
