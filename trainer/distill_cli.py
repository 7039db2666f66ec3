"""`bpp-distill`: train a fast local keyframe detector on labeled episodes.

```
bpp-distill PATH... --task T --out detectors/T [--steps N] [--image-size PX]
```

The labels are the task's sidecars (`bpp-label` output, reviewed or not; `--labels DIR` when
they were written with `bpp-label --out DIR`). At the end the held-out episodes are scored
like `bpp-label score` (against reviewed keyframes, else sim ground truth, else the teacher's
own answers). Use the result with `bpp-label ... --vlm detector --model detectors/T`.

Exit status: 0 trained and saved; 1 error (no labels, unreadable episodes); 2 usage error.
"""

from __future__ import annotations

import argparse
import logging
import sys
from collections.abc import Sequence
from pathlib import Path

from data_schemas.cli_flags import add_version
from data_schemas.errors import BppError
from data_schemas.tasks import get_task

log = logging.getLogger(__name__)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bpp-distill",
        description="Train a fast local keyframe detector on labeled episodes; use it with "
        "bpp-label ... --vlm detector --model DIR.",
        epilog="exit status: 0 trained and saved, 1 error (no labels, unreadable episodes), "
        "2 usage",
    )
    add_version(p)
    p.add_argument(
        "paths", nargs="+", type=Path, metavar="PATH", help="labeled episodes or folders of them"
    )
    p.add_argument("--task", default="", help="task name (or the name in --task-file); required")
    p.add_argument(
        "--task-file",
        type=Path,
        metavar="FILE",
        help="custom task as TOML ([task] table); default: none",
    )
    p.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="detector folder to write (detector.json and its weights)",
    )
    p.add_argument(
        "--labels",
        type=Path,
        metavar="DIR",
        help="sidecar folder, as bpp-label --out wrote it (default: beside the episodes)",
    )
    p.add_argument(
        "--steps", type=int, default=400, metavar="N", help="training steps (default 400)"
    )
    p.add_argument(
        "--image-size",
        type=int,
        default=64,
        metavar="PX",
        help="square input side, px, 16-512 (default 64)",
    )
    p.add_argument(
        "--batch-size", type=int, default=32, metavar="N", help="samples per step (default 32)"
    )
    p.add_argument(
        "--lr", type=float, default=2e-3, help="peak learning rate of AdamW (default 0.002)"
    )
    p.add_argument(
        "--backbone",
        choices=("resnet10", "resnet18", "resnet34"),
        default="resnet10",
        help="image encoder (default resnet10)",
    )
    p.add_argument(
        "--width", type=int, default=16, metavar="N", help="ResNet base width (default 16)"
    )
    p.add_argument(
        "--reviewed-weight",
        type=float,
        default=3.0,
        metavar="W",
        help="how much more often human-reviewed episodes are drawn (default 3)",
    )
    p.add_argument(
        "--val-fraction",
        type=float,
        default=0.25,
        metavar="F",
        help="fraction of the episodes held out and scored at the end (default 0.25)",
    )
    p.add_argument(
        "--tau",
        type=float,
        default=1.0,
        metavar="S",
        help="scoring tolerance of a keyframe's time, s (default 1)",
    )
    p.add_argument(
        "--seed", type=int, default=0, metavar="N", help="seed of init and sampling (default 0)"
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="torch CPU threads (default: torch's choice, all cores)",
    )
    return p


def _flushed(line: str) -> None:
    print(f"bpp-distill: {line}", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def usage(msg: str) -> int:
        print(f"bpp-distill: error: {msg}", file=sys.stderr)
        return 2

    if not args.task and not args.task_file:
        return usage("--task is required (or --task-file)")
    if args.steps < 1 or args.batch_size < 1 or args.width < 1:
        return usage("--steps, --batch-size and --width must be positive")
    if not 16 <= args.image_size <= 512:
        return usage("--image-size must be between 16 and 512")
    if not 0 <= args.val_fraction < 1 or args.reviewed_weight <= 0:
        return usage("--val-fraction must be in [0, 1) and --reviewed-weight positive")
    try:
        task = get_task(args.task, args.task_file)
    except BppError as e:
        return usage(str(e))
    import torch  # torch, the readers and the trainer only after parsing: --help is instant

    from data_schemas.readers import discover_items
    from labeler import scoring
    from trainer.distill.train import DistillConfig, distill

    if args.threads:
        torch.set_num_threads(args.threads)
    found = discover_items(args.paths)
    for msg in found.problems:  # a path or folder that cannot be searched: one warning each
        log.warning(msg)
    items = list(found.episodes)
    if not items:
        print("bpp-distill: no episodes found", file=sys.stderr)
        return 1
    cfg = DistillConfig(
        steps=args.steps,
        image_size=args.image_size,
        batch_size=args.batch_size,
        lr=args.lr,
        backbone=args.backbone,
        width=args.width,
        reviewed_weight=args.reviewed_weight,
        val_fraction=args.val_fraction,
        seed=args.seed,
    )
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
        f"bpp-label ... --vlm detector --model {res.folder}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
