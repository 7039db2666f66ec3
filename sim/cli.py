"""`bpp-sim`: list the sim tasks and record scripted expert demos as MCAP episodes.

```
bpp-sim list
bpp-sim record TASK OUT_DIR -n N [--seed S] [--image-size PX] [--styles a,b,c]
    [--appearance colour_caps,keypad_camera]
```
Episodes go to `OUT_DIR/<task>_<seed:04d>.mcap` for seeds S, S+1, ...; a failed demo is
discarded and the next seed is used. The expert's operator style goes round-robin over
`--styles` by seed (seed S + i gets style i mod len; default: the training mix
steady,quick,deliberate; `--styles original` records the script from before styles) and is in
each episode's `bpp.episode` metadata, as are the `--appearance` options (`sim.appearance`:
what the cameras show, never what happens). Exit status: 0 all N recorded, 1 error or too many
failures, 2 usage error.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from data_schemas.cli_flags import (
    add_flags,
    checked,
    command_parser,
    flag,
    flag_set,
    subcommands,
)
from data_schemas.errors import BppError
from data_schemas.progress import Progress
from data_schemas.tasks import BUILTIN_TASKS
from sim.appearance import AppearanceError
from sim.styles import (
    STYLES,
    TRAINING_MIX,
    UnknownStyleError,
    known_styles,
    parse_styles,
    style_for_seed,
    style_role,
)

#: Give up after this many attempts per requested episode.
MAX_ATTEMPTS_PER_EPISODE = 3


@flag_set
class RecordFlags:
    """What `bpp-sim record` was told."""

    #: sim task: {tasks} (`bpp-sim list` says what each is)
    task: str = flag("", positional=True, metavar="TASK")
    #: folder for the episodes
    out_dir: Path = flag(Path(), positional=True, metavar="OUT_DIR")
    #: number of successful episodes (default 1)
    n: int = flag(1, name="-", short="-n", ge=1)
    #: first episode seed (default 0)
    seed: int = flag(0, metavar="S")
    #: square camera image side, px, 16-512 (default 128)
    image_size: int = flag(128, metavar="PX", ge=16, le=512)
    #: operator styles, round-robin over the episodes (default: the training mix {mix};
    #: known: {known})
    styles: str = flag(",".join(TRAINING_MIX), metavar="A,B,...")
    #: scene appearance options, which change what the cameras show and nothing that
    #: happens (the password tasks: colour_caps, keypad_camera; default none; recorded in
    #: the episode metadata and used by bpp-eval)
    appearance: str = flag("", metavar="A,B")


def _parser() -> argparse.ArgumentParser:
    sim_tasks = ", ".join(sorted(n for n, t in BUILTIN_TASKS.items() if t.sim))
    p = command_parser(
        "bpp-sim",
        "List the sim tasks and record scripted expert demos as MCAP episodes "
        f"(tasks: {sim_tasks}).",
    )
    sub = subcommands(p, "{list,record}")
    command_parser(
        "list",
        sub=sub,
        help="list the sim tasks and operator styles with a line each",
        version=False,
    )
    r = command_parser(
        "record",
        "Record N successful scripted expert demos of TASK as MCAP episodes, "
        "OUT_DIR/<task>_<seed:04d>.mcap (a failed demo is discarded and the next seed used).",
        sub=sub,
        help="record scripted expert demos as MCAP episodes",
        version=False,
    )
    fill = {"tasks": sim_tasks, "mix": ",".join(TRAINING_MIX), "known": known_styles()}
    add_flags(r, RecordFlags, fill=fill)
    return p


def _list() -> int:
    from sim.tasks import TASKS

    for name, spec in sorted(TASKS.items()):
        task = BUILTIN_TASKS.get(name)
        rate = f"{task.rate_hz:g} Hz" if task else "-"
        print(
            f"{name:22s} signal={spec.signal:15s} query rate={rate:6s} "
            f"horizon={spec.horizon_s:g} s  {spec.summary}"
        )
    for name, style in STYLES.items():
        print(f"style {name:16s} {style_role(name):15s} {style.summary}")
    return 0


def _record(args: RecordFlags, problem: str | None) -> int:
    """`bpp-sim record`: `problem` is the flags' range error, reported once the task is
    known to exist (an unknown task is the first thing to fix)."""
    from sim.env import get_spec, make_env, recording_horizon_s
    from sim.record import record_episode

    get_spec(args.task)
    if problem is not None:
        print(f"bpp-sim: {problem}", file=sys.stderr)
        return 2
    try:
        styles = parse_styles(args.styles)
    except UnknownStyleError as e:
        print(f"bpp-sim: --styles: {e}", file=sys.stderr)
        return 2
    try:
        env = make_env(
            args.task,
            seed=args.seed,
            image_size=args.image_size,
            appearance=args.appearance,
            horizon_s=recording_horizon_s(args.task, styles),
        )
    except AppearanceError as e:
        print(f"bpp-sim: --appearance: {e}", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    done, failed, seed = 0, [], args.seed
    # One flushed line per episode, on a terminal too (each takes seconds): the log of a
    # long recording shows where it is and how long is left.
    progress = Progress("bpp-sim", args.n, "episode", bar=False)
    try:
        while done < args.n and seed - args.seed < args.n * MAX_ATTEMPTS_PER_EPISODE:
            style = style_for_seed(styles, seed - args.seed)
            res = record_episode(args.task, seed, args.out_dir, env=env, style=style)
            verdict = f"style={style} success={str(res.success).lower()} score={res.score:.2f}"
            if res.path is None:
                failed.append(seed)
                progress.report(
                    f"seed {seed}: expert failed ({verdict}, {res.duration_s:.1f} s), discarded"
                )
            else:
                done += 1
                progress.update(1, f"{res.path}  {res.duration_s:.1f} s  {verdict}")
            seed += 1
    finally:
        env.close()
    tried = done + len(failed)
    print(
        f"recorded {done}/{args.n} {args.task} episodes in {args.out_dir} "
        f"({time.perf_counter() - t0:.1f} s); expert success rate {done}/{tried} "
        f"({100 * done / tried:.0f}%); styles {','.join(styles)}"
        + (f"; appearance {env.appearance.text()}" if env.appearance.text() else "")
        + (f"; discarded seeds {failed}" if failed else "")
    )
    return 0 if done == args.n else 1


def main(argv: Sequence[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _list() if args.cmd == "list" else _record(*checked(RecordFlags, args))
    except BppError as e:
        print(f"bpp-sim: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
