"""`bpp-view PATH... --task NAME`: review and correct keyframes in the browser.

Prints the URL and serves until interrupted. Listens on 127.0.0.1 unless `--host` says
otherwise (then it warns); whatever the bind, answers only requests whose Host names this
server (DNS rebinding) and WebSocket handshakes from its own origin; never opens a share
URL; never opens a file outside the folders it was given.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

from data_schemas.cli_flags import (
    add_flags,
    command_parser,
    flag,
    flag_set,
    parse_command,
)
from data_schemas.errors import BppError
from data_schemas.tasks import BUILTIN_TASKS, get_task


@flag_set
class ViewFlags:
    """What `bpp-view` was told."""

    #: episodes, or folders searched for them: MCAP (*.mcap), ROS 1 bags (*.bag), ROS 2 bag
    #: folders (with metadata.yaml), ALOHA HDF5 (*.hdf5) and LeRobot dataset folders (HDF5
    #: and LeRobot need pip install 'bpp[formats]')
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: task whose keyframes to review: {tasks}, or the name in --task-file
    task: str = flag("", required=True)
    #: TOML file of a custom task (default: none; --task is a built-in task)
    task_file: Path | None = flag(None, metavar="FILE")
    #: address to listen on (default 127.0.0.1; others are reachable from other machines)
    host: str = flag("127.0.0.1")
    #: with --host other than loopback: a further name browsers may use to reach this
    #: server (a DNS name, a proxy in front); this machine's host name and addresses are
    #: always allowed (repeatable)
    allow_host: tuple[str, ...] = flag((), metavar="NAME")
    #: port (default 8080; the next free one is used when taken)
    port: int = flag(8080, metavar="N", ge=0, le=65535, error="{flag} {value}: must be 0..65535")
    #: URDF of the robot: shown in the 3D view, posed from the episode's joint states (box,
    #: cylinder and sphere visuals; meshes show as frames; default: no robot shown)
    urdf: Path | None = flag(None, metavar="FILE")
    #: folder the sidecars were written to by `bpp-label --out` (default: beside the
    #: episodes)
    out: Path | None = flag(None, metavar="DIR")


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "bpp-view",
        "Review and correct keyframes in the browser: prints the URL and serves "
        "until interrupted (Ctrl+C).",
    )
    add_flags(p, ViewFlags, fill={"tasks": ", ".join(sorted(BUILTIN_TASKS))})
    return p


def main(argv: Sequence[str] | None = None) -> int:
    args, problem = parse_command(build_parser(), ViewFlags, argv)
    from viewer.security import bind_warning

    try:
        task = get_task(args.task, args.task_file)
        robot = None
        if args.urdf is not None:
            from viewer.robot import parse_urdf

            if not args.urdf.is_file():
                raise BppError(f"{args.urdf}: no such URDF file; fix --urdf")
            robot = parse_urdf(args.urdf)
        if problem is not None:
            raise BppError(problem)
        # Imported late: viser is heavy and only needed once the arguments are valid.
        from viewer.app import ReviewApp
        from viewer.catalog import Catalog
        from viewer.security import start_server

        catalog = Catalog(args.paths, task.name, args.out)
    except BppError as e:
        print(f"bpp-view: {e}", file=sys.stderr)
        return 2
    for line in catalog.skipped:
        print(f"bpp-view: {line}", file=sys.stderr)
    warning = bind_warning(args.host)
    if warning:
        print(warning, file=sys.stderr)
    try:
        server, _stats = start_server(
            args.host, args.port, label=f"bpp review · {task.name}", allow_hosts=args.allow_host
        )
    except (BppError, OSError) as e:
        print(f"bpp-view: {e}", file=sys.stderr)
        return 1
    app = ReviewApp(server, catalog, task, robot=robot)
    host = f"[{args.host}]" if ":" in args.host else args.host
    print(f"bpp-view: {len(catalog.entries)} episodes, task {task.name}")
    print(f"http://{host}:{server.get_port()}", flush=True)
    stop = threading.Event()
    got: list[int] = []

    def on_signal(signum: int, _frame: object) -> None:
        got.append(signum)
        stop.set()

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGTERM, on_signal) if main_thread else None
    try:
        while not stop.wait(0.5):  # a timed wait, so SIGINT is seen at once
            pass
    except KeyboardInterrupt:
        got.append(signal.SIGINT)
    finally:
        if main_thread:
            signal.signal(signal.SIGTERM, previous)
        app.stop()
        server.stop()
    name = signal.Signals(got[0]).name if got else "signal"
    print(f"bpp-view: stopped ({name}); saved edits are on disk", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
