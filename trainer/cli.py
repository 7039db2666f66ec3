"""`bpp-train`: train BPP or a baseline on recorded (and, for bpp, labeled) episodes.

Exit status: 0 trained; 1 an error (bad episodes, missing sidecars, damaged checkpoint,
a run folder in use or holding a run, a full disk); 2 usage error; 3 a NaN/inf loss,
gradient, batch or weight stopped the run (nothing from that step is saved; the previous
checkpoint stays valid); 130/143 SIGINT/SIGTERM stopped the run after saving a checkpoint
of the step it was in.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from data_schemas.cli_flags import add_version
from data_schemas.errors import BppError
from data_schemas.tasks import BUILTIN_TASKS, get_task
from trainer.config import PRESETS, TrainConfig, make_config
from trainer.experiment_log import LOG_NAMES, missing_extra
from trainer.flags import Flag, add_config_flags, config_overrides, preset_summary
from trainer.saved_config import SavedConfigError, load_saved, rerun_config

if TYPE_CHECKING:
    from trainer.preempt import StopRequest

EXIT_ERROR = 1
EXIT_NONFINITE = 3
#: The preset a run starts from when neither --preset nor --config says otherwise.
DEFAULT_PRESET = "small"


#: The TrainConfig fields that are flags (help, type and choices come from the field).
FLAGS = (
    Flag("method", required=True),
    Flag("steps"),
    Flag("batch_size"),
    Flag("latency_s", "--latency", metavar="S"),
    Flag("cameras", metavar="TOPIC", aliases=("--camera",)),
    Flag("action_topic", metavar="TOPIC"),
    Flag("proprio_topic", metavar="TOPIC"),
    Flag("image_size"),
    Flag("chunk"),
    Flag("lr"),
    Flag("warmup_steps"),
    Flag("seed"),
    Flag("device"),
    Flag("precision"),
    Flag("log_every"),
    Flag("ckpt_every"),
    Flag("num_workers"),
    Flag("episode_group"),
    Flag("cache_dir", metavar="DIR"),
    Flag("sidecar_dir", "--sidecars", metavar="DIR"),
    Flag("prediction"),
    Flag("global_cond"),
    Flag("ptp_weight"),
    Flag("val_fraction"),
    Flag("val_episodes", metavar="N"),
    Flag("history_window"),
    Flag("history_pad"),
    Flag("keyframe_count_cond"),
    Flag("encoder_init", "--init-encoder", metavar="RUN_DIR"),
    Flag("freeze_encoder"),
    Flag("history_horizon_s", "--history-horizon", metavar="S"),
    Flag("history_stride_s", "--history-stride", metavar="S"),
    # Model size overrides (tests and experiments).
    Flag("backbone"),
    Flag("encoder_width"),
    Flag("d_model"),
    Flag("n_layers", "--layers"),
    Flag("n_heads", "--heads"),
)


def parser(rerun: bool = False) -> argparse.ArgumentParser:
    """The bpp-train parser; `rerun` (a `--config` is on the command line): PATH, --task
    and --method may come from the saved config instead."""
    p = argparse.ArgumentParser(
        prog="bpp-train",
        description="Train BPP or a baseline on recorded (and, for bpp, labeled) episodes.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 error, 2 usage, 3 non-finite loss/gradient/batch/weights, "
        "130/143 stopped by SIGINT/SIGTERM (a checkpoint of the step is saved)",
    )
    add_version(p)
    p.add_argument(
        "paths",
        nargs="*" if rerun else "+",
        type=Path,
        metavar="PATH",
        help="episodes or folders of episodes (MCAP, ROS 1/2 bags, ALOHA HDF5, LeRobot); "
        "with --config, default: the saved run's",
    )
    p.add_argument(
        "--config",
        type=Path,
        metavar="RUN/config.json",
        help="train again with a saved run's configuration and episodes (its config.json or "
        "run folder); the flags given override it, and PATH, --task and --method may be "
        "left out (default: none, start from --preset)",
    )
    p.add_argument(
        "--task",
        required=not rerun,
        help=f"task name: {', '.join(sorted(BUILTIN_TASKS))}, or the name in --task-file",
    )
    p.add_argument(
        "--task-file", type=Path, metavar="FILE", help="custom task as TOML (default: none)"
    )
    p.add_argument(
        "--out",
        required=True,
        type=Path,
        metavar="RUN_DIR",
        help="run folder: config.json, metrics.jsonl, loss.png and the checkpoints",
    )
    p.add_argument(
        "--preset",
        choices=sorted(PRESETS),
        help="starting values of the flags below, each overridden when given: "
        + preset_summary(PRESETS, FLAGS, DEFAULT_PRESET).replace("%", "%%"),
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue RUN_DIR's last checkpoint (without it, a RUN_DIR that holds a "
        "trained run is refused)",
    )
    p.add_argument(
        "--stop-at",
        type=int,
        metavar="STEP",
        help="stop and checkpoint after STEP steps; the LR schedule still follows "
        "--steps (continue with --resume)",
    )
    p.add_argument(
        "--threads",
        type=int,
        metavar="N",
        help="CPU threads for torch (default: torch's choice; 1 is faster on a "
        "machine shared with other jobs)",
    )
    p.add_argument(
        "--log",
        choices=LOG_NAMES,
        default="none",
        help="also send the metrics rows to TensorBoard (RUN_DIR/tensorboard/; pip install "
        "'bpp[tensorboard]') or Weights & Biases (project bpp; pip install 'bpp[wandb]'); "
        "metrics.jsonl and loss.png are written either way (default none)",
    )
    p.add_argument(
        "--strict",
        action="store_true",
        help="stop (exit 1) if any episode cannot be used, instead of skipping it",
    )
    flags = [dataclasses.replace(f, required=False) for f in FLAGS] if rerun else FLAGS
    add_config_flags(p, TrainConfig, flags, PRESETS, DEFAULT_PRESET)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rerun = any(a == "--config" or a.startswith("--config=") for a in argv)
    args = parser(rerun).parse_args(argv)
    problem = missing_extra(args.log)  # before any episode is read or torch imported
    if problem is not None:
        print(f"bpp-train: {problem}", file=sys.stderr)
        return 2
    from trainer.preempt import Interrupted, stop_signals

    try:
        # From the start: a SIGTERM while torch imports is one line too, not a bare 143.
        with stop_signals() as signals:
            return _main(args, signals)
    except Interrupted as e:
        print(f"bpp-train: {args.out}: {e.line()}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("bpp-train: interrupted; continue with --resume", file=sys.stderr)
        return 130


def _main(args: argparse.Namespace, signals: StopRequest) -> int:
    from trainer.checkpoint import NonFiniteError
    from trainer.loop import train
    from trainer.run_folder import ResumeFlagError

    overrides = config_overrides(args, FLAGS)
    if args.encoder_init:  # the run is found again from any working directory
        overrides["encoder_init"] = str(Path(args.encoder_init).resolve())
    if args.threads is not None:
        import torch

        torch.set_num_threads(max(1, args.threads))
    try:
        saved = load_saved(args.config) if args.config is not None else None
        if saved is not None and args.preset is not None:
            print(
                f"bpp-train: --preset and --config: pick one ({saved.path} already holds "
                "its preset's values; flags override them)",
                file=sys.stderr,
            )
            return 2
        task = get_task(args.task or (saved.cfg.task if saved else ""), args.task_file)
        if saved is not None:
            cfg = rerun_config(saved, {**overrides, "task": task.name})
        else:
            cfg = make_config(args.preset or DEFAULT_PRESET, task=task.name, **overrides)
        paths = args.paths or (list(saved.paths) if saved else [])
        if not paths:  # only a saved run can leave PATH out
            print(f"bpp-train: {args.config}: lists no episodes; pass PATH", file=sys.stderr)
            return 2
        for name in ("steps", "batch_size", "image_size", "chunk", "log_every", "ckpt_every"):
            if getattr(cfg, name) < 1:
                print(f"bpp-train: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
                return 2
        if cfg.val_episodes is not None and cfg.val_episodes < 0:
            print("bpp-train: --val-episodes must not be negative", file=sys.stderr)
            return 2
        for name in ("action_topic", "proprio_topic"):
            if getattr(args, name) == "":
                print(f"bpp-train: --{name.replace('_', '-')} needs a name", file=sys.stderr)
                return 2
        if args.stop_at is not None and args.stop_at < 1:
            print("bpp-train: --stop-at must be at least 1", file=sys.stderr)
            return 2
        given = frozenset(k for k, v in overrides.items() if v is not None)
        result = train(
            paths,
            cfg,
            task,
            args.out,
            args.resume,
            args.stop_at,
            given=given,
            strict=args.strict,
            signals=signals,
            log=args.log,
        )
    except (ResumeFlagError, SavedConfigError) as e:
        print(f"bpp-train: {e}", file=sys.stderr)
        return 2
    except NonFiniteError as e:
        print(f"bpp-train: stopped: {e}", file=sys.stderr)
        return EXIT_NONFINITE
    except BppError as e:
        print(f"bpp-train: {e}", file=sys.stderr)
        return EXIT_ERROR
    if os.environ.get("RANK", "0") != "0":
        return 0
    if not result.trained:
        print(
            f"{args.out}: already trained to step {result.step}; nothing to do (pass --steps "
            f"above {result.step} to train on)"
        )
    else:
        print(f"{args.out}: trained to step {result.step}, loss {result.last_loss:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
