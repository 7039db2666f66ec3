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
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from data_schemas.cli_flags import (
    Flag,
    add_flags,
    command_parser,
    flag,
    flag_set,
    flags_of,
    from_namespace,
    range_problem,
    typed_values,
)
from data_schemas.errors import BppError
from data_schemas.tasks import BUILTIN_TASKS, get_task
from trainer.core.config import PRESETS, TrainConfig, make_config
from trainer.core.experiment_log import LOG_NAMES, missing_extra
from trainer.flags import add_config_flags, preset_summary
from trainer.train.saved_config import SavedConfigError, load_saved, rerun_config

if TYPE_CHECKING:
    from trainer.train.preempt import StopRequest

EXIT_ERROR = 1
EXIT_NONFINITE = 3
#: The preset a run starts from when neither --preset nor --config says otherwise.
DEFAULT_PRESET = "small"


#: The TrainConfig fields that are flags (help, type and choices come from the field).
FLAGS: tuple[Flag, ...] = (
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
    Flag("image_encoder"),
    Flag("backbone"),
    Flag("encoder_width"),
    Flag("feature_stride"),
    Flag("image_pool"),
    Flag("keypoints"),
    Flag("d_model"),
    Flag("n_layers", "--layers"),
    Flag("n_heads", "--heads"),
)


@flag_set
class TrainFlags:
    """What bpp-train was told besides the config (`FLAGS` holds the config's flags)."""

    #: episodes or folders of episodes (MCAP, ROS 1/2 bags, ALOHA HDF5, LeRobot); with
    #: --config, default: the saved run's
    paths: tuple[Path, ...] = flag((), positional=True, nargs="+", metavar="PATH")
    #: train again with a saved run's configuration and episodes (its config.json or run
    #: folder); the flags given override it, and PATH, --task and --method may be left out
    #: (default: none, start from --preset)
    config: Path | None = flag(None, metavar="RUN/config.json")
    #: task name: {tasks}, or the name in --task-file
    task: str | None = flag(None, required=True)
    #: custom task as TOML (default: none)
    task_file: Path | None = flag(None, metavar="FILE")
    #: run folder: config.json, metrics.jsonl, loss.png and the checkpoints
    out: Path = flag(Path(), required=True, metavar="RUN_DIR")
    #: starting values of the flags below, each overridden when given: {presets}
    preset: str | None = flag(None, choices=sorted(PRESETS))
    #: continue RUN_DIR's last checkpoint (without it, a RUN_DIR that holds a trained run is
    #: refused)
    resume: bool = flag(False)
    #: stop and checkpoint after STEP steps; the LR schedule still follows --steps (continue
    #: with --resume)
    stop_at: int | None = flag(None, metavar="STEP", ge=1)
    #: CPU threads for torch (default: torch's choice; 1 is faster on a machine shared with
    #: other jobs)
    threads: int | None = flag(None, metavar="N")
    #: also send the metrics rows to TensorBoard (RUN_DIR/tensorboard/; pip install
    #: 'bpp[tensorboard]') or Weights & Biases (project bpp; pip install 'bpp[wandb]');
    #: metrics.jsonl and loss.png are written either way (default none)
    log: str = flag("none", choices=LOG_NAMES)
    #: stop (exit 1) if any episode cannot be used, instead of skipping it
    strict: bool = flag(False)


def parser(rerun: bool = False) -> argparse.ArgumentParser:
    """The bpp-train parser; `rerun` (a `--config` is on the command line): PATH, --task
    and --method may come from the saved config instead."""
    p = command_parser(
        "bpp-train",
        "Train BPP or a baseline on recorded (and, for bpp, labeled) episodes.",
        raw=True,
        epilog="exit status: 0 ok, 1 error, 2 usage, 3 non-finite loss/gradient/batch/weights, "
        "130/143 stopped by SIGINT/SIGTERM (a checkpoint of the step is saved)",
    )
    own, flags = flags_of(TrainFlags), FLAGS
    if rerun:
        own, flags = tuple(map(_rerun, own)), tuple(map(_rerun, flags))
    fill = {
        "tasks": ", ".join(sorted(BUILTIN_TASKS)),
        "presets": preset_summary(PRESETS, FLAGS, DEFAULT_PRESET),
    }
    add_flags(p, TrainFlags, own, fill=fill)
    add_config_flags(p, TrainConfig, flags, PRESETS, DEFAULT_PRESET)
    return p


def _rerun(f: Flag) -> Flag:
    """`f` as a rerun (`--config`) takes it: PATH, --task and --method may come from the
    saved run, so only --out stays required."""
    if f.positional:
        return dataclasses.replace(f, nargs="*")
    return dataclasses.replace(f, required=f.required and f.field == "out")


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    rerun = any(a == "--config" or a.startswith("--config=") for a in argv)
    ns = parser(rerun).parse_args(argv)
    args, overrides = from_namespace(TrainFlags, ns), typed_values(ns, FLAGS)
    problem = missing_extra(args.log)  # before any episode is read or torch imported
    if problem is not None:
        print(f"bpp-train: {problem}", file=sys.stderr)
        return 2
    from trainer.train.preempt import Interrupted, stop_signals

    try:
        # From the start: a SIGTERM while torch imports is one line too, not a bare 143.
        with stop_signals() as signals:
            return _main(args, overrides, signals)
    except Interrupted as e:
        print(f"bpp-train: {args.out}: {e.line()}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("bpp-train: interrupted; continue with --resume", file=sys.stderr)
        return 130


def _usage(cfg: TrainConfig, args: TrainFlags, overrides: Mapping[str, Any]) -> str | None:
    """Why the config or the flags cannot make a run (a range, an empty topic), else None."""
    problem = range_problem(TrainConfig, cfg, FLAGS)
    if problem is not None:
        return problem
    for name in ("action_topic", "proprio_topic"):
        if overrides.get(name) == "":
            return f"--{name.replace('_', '-')} needs a name"
    return range_problem(TrainFlags, args)


def _main(args: TrainFlags, overrides: dict[str, Any], signals: StopRequest) -> int:
    """Train as `args` say; `overrides`: the config flags the user typed, by field (the
    others are unset, so the preset, the saved run or the resumed run decides them)."""
    from trainer.core.checkpoint import NonFiniteError
    from trainer.train.loop import train
    from trainer.train.run_folder import ResumeFlagError

    if overrides.get("encoder_init"):  # the run is found again from any working directory
        overrides["encoder_init"] = str(Path(overrides["encoder_init"]).resolve())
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
        paths = list(args.paths) or (list(saved.paths) if saved else [])
        if not paths:  # only a saved run can leave PATH out
            print(f"bpp-train: {args.config}: lists no episodes; pass PATH", file=sys.stderr)
            return 2
        problem = _usage(cfg, args, overrides)
        if problem is not None:
            print(f"bpp-train: {problem}", file=sys.stderr)
            return 2
        result = train(
            paths,
            cfg,
            task,
            args.out,
            args.resume,
            args.stop_at,
            overrides=overrides,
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
