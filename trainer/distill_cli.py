"""`bpp-distill`: train a fast local keyframe detector on labeled episodes.

```
bpp-distill PATH... --task T --out detectors/T [--steps N] [--image-size PX]
```

The labels are the task's sidecars (`bpp-label` output, reviewed or not; `--labels DIR` when
they were written with `bpp-label --out DIR`). At the end the held-out episodes are scored
like `bpp-label score` (against reviewed keyframes, else sim ground truth, else the teacher's
own answers). Use the result with `bpp-label ... --vlm distilled --model detectors/T`.

Exit status: 0 trained and saved; 1 error (no labels, unreadable episodes); 2 usage error.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from data_schemas.cli_flags import (
    add_flags,
    command_parser,
    default_note,
    flag,
    flag_set,
    parse_command,
    shared,
    values_for,
)
from data_schemas.errors import BppError
from data_schemas.tasks import get_task
from trainer.core.config import Backbone
from trainer.core.distill_config import DistillConfig

log = logging.getLogger(__name__)


@flag_set
class DistillFlags:
    """What `bpp-distill` was told: the training settings are `DistillConfig`'s fields."""

    #: labeled episodes or folders of them
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: task name (or the name in --task-file); required
    task: str = flag("")
    #: custom task as TOML ([task] table); default: none
    task_file: Path | None = flag(None, metavar="FILE")
    #: detector folder to write (detector.json and its weights)
    out: Path = flag(Path(), required=True, metavar="DIR")
    #: sidecar folder, as bpp-label --out wrote it (default: beside the episodes)
    labels: Path | None = flag(None, metavar="DIR")
    steps: int = shared(DistillConfig, "steps")
    image_size: int = shared(DistillConfig, "image_size")
    batch_size: int = shared(DistillConfig, "batch_size")
    lr: float = shared(DistillConfig, "lr")
    backbone: Backbone = shared(DistillConfig, "backbone")
    width: int = shared(DistillConfig, "width")
    reviewed_weight: float = shared(DistillConfig, "reviewed_weight")
    val_fraction: float = shared(DistillConfig, "val_fraction")
    #: scoring tolerance of a keyframe's time, s
    tau: float = flag(1.0, metavar="S")
    seed: int = shared(DistillConfig, "seed")
    #: torch CPU threads (default: torch's choice, all cores)
    threads: int | None = flag(None, metavar="N")


def build_parser() -> argparse.ArgumentParser:
    p = command_parser(
        "bpp-distill",
        "Train a fast local keyframe detector on labeled episodes; use it with "
        "bpp-label ... --vlm distilled --model DIR.",
        epilog="exit status: 0 trained and saved, 1 error (no labels, unreadable episodes), "
        "2 usage",
    )
    add_flags(p, DistillFlags, note=default_note(DistillFlags))
    return p


def _flushed(line: str) -> None:
    print(f"bpp-distill: {line}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args, problem = parse_command(build_parser(), DistillFlags, argv)

    def usage(msg: str) -> int:
        print(f"bpp-distill: error: {msg}", file=sys.stderr)
        return 2

    if not args.task and not args.task_file:
        return usage("--task is required (or --task-file)")
    if problem is not None:
        return usage(problem)
    try:
        task = get_task(args.task, args.task_file)
    except BppError as e:
        return usage(str(e))
    import torch  # torch, the readers and the trainer only after parsing: --help is instant

    from data_schemas.readers import discover_items
    from labeler import scoring
    from trainer.distill.train import distill

    if args.threads:
        torch.set_num_threads(args.threads)
    found = discover_items(args.paths)
    for msg in found.problems:  # a path or folder that cannot be searched: one warning each
        log.warning(msg)
    items = list(found.episodes)
    if not items:
        print("bpp-distill: no episodes found", file=sys.stderr)
        return 1
    cfg = values_for(DistillConfig, args)
    try:
        # flushed: the step lines reach a log file (nohup, SLURM) as they happen
        res = distill(items, task, args.out, cfg, args.labels, args.tau, log=_flushed)
    except BppError as e:
        print(f"bpp-distill: {e}", file=sys.stderr)
        return 1
    for msg in res.skipped:
        print(f"skipped: {msg}", file=sys.stderr)
    if res.val:
        rows = [(f"{r.path.name} [{r.reference}]", scoring.score(r.counts)) for r in res.val]
        rows.append(("held-out overall", scoring.overall([r.counts for r in res.val])))
        print(scoring.table(rows))
        accs = [r.teacher_accuracy for r in res.val if r.teacher_accuracy is not None]
        if accs:
            print(f"held-out query accuracy vs the teacher's answers: {sum(accs) / len(accs):.3f}")
    else:
        print("no held-out episode (fewer than 2 labeled episodes): nothing scored")
    print(
        f"saved {res.folder} ({res.train_episodes} train episodes, {res.train_queries} queries; "
        f"{res.ms_per_query:.1f} ms/query on this CPU); use it with "
        f"bpp-label ... --vlm distilled --model {res.folder}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
