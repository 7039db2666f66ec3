"""`bpp-train`: train BPP or a baseline on recorded (and, for bpp, labeled) episodes.

Exit status: 0 trained; 1 an error (bad episodes, missing sidecars, damaged checkpoint);
2 usage error; 3 a NaN/inf loss, gradient, batch or weight stopped the run (nothing from
that step is saved; the previous checkpoint stays valid).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from data_schemas.errors import BppError
from data_schemas.tasks import get_task
from trainer.config import METHODS, PRESETS, make_config

EXIT_ERROR = 1
EXIT_NONFINITE = 3


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bpp-train",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 error, 2 usage, 3 non-finite loss/gradient/batch/weights",
    )
    p.add_argument(
        "paths", nargs="+", type=Path, metavar="PATH", help="episodes or folders of episodes"
    )
    p.add_argument("--task", required=True, help="task name (see data_schemas.tasks)")
    p.add_argument("--task-file", type=Path, help="custom task TOML")
    p.add_argument("--method", required=True, choices=METHODS)
    p.add_argument("--out", required=True, type=Path, metavar="RUN_DIR", help="run folder")
    p.add_argument("--preset", default="small", choices=sorted(PRESETS))
    p.add_argument("--steps", type=int, help="total optimizer steps")
    p.add_argument("--batch-size", type=int, help="global batch size")
    p.add_argument(
        "--latency",
        type=float,
        dest="latency_s",
        help="keyframe latency Delta for bpp, seconds (default: 3 for data labeled by a "
        "remote VLM, 0 when a local detector labeled it: the stub or a distilled detector)",
    )
    p.add_argument("--resume", action="store_true", help="continue RUN_DIR's last checkpoint")
    p.add_argument(
        "--cameras",
        action="append",
        metavar="TOPIC",
        help="image topic to use (repeatable; default all)",
    )
    p.add_argument("--image-size", type=int, help="training resolution, px")
    p.add_argument("--chunk", type=int, help="action chunk length")
    p.add_argument("--lr", type=float, help="peak learning rate")
    p.add_argument("--warmup-steps", type=int)
    p.add_argument("--seed", type=int)
    p.add_argument("--device", help="auto, cpu, cuda, cuda:N")
    p.add_argument("--precision", choices=["auto", "bf16", "fp32"])
    p.add_argument("--log-every", type=int)
    p.add_argument("--ckpt-every", type=int)
    p.add_argument("--num-workers", type=int)
    p.add_argument(
        "--episode-group",
        type=int,
        help="draw samples in runs of N from one episode (shares keyframes; default 1)",
    )
    p.add_argument(
        "--threads",
        type=int,
        help="CPU threads for torch (default: torch's choice; 1 is faster on a "
        "machine shared with other jobs)",
    )
    p.add_argument("--cache-dir", help="frame cache folder (default RUN_DIR/../.bpp_frame_cache)")
    p.add_argument(
        "--sidecars",
        dest="sidecar_dir",
        metavar="DIR",
        help="read sidecars from DIR, as written by `bpp-label --out DIR` (read-only datasets)",
    )
    p.add_argument(
        "--prediction",
        choices=["sample", "epsilon"],
        help="what the denoiser predicts: the clean chunk (sample, default) or the noise",
    )
    p.add_argument(
        "--global-cond",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="add the global conditioning vector to every action query (default on)",
    )
    p.add_argument("--ptp-weight", type=float, help="weight of PTP's past-action loss")
    p.add_argument(
        "--val-fraction",
        type=float,
        help="hold out this fraction of the episodes; metrics.jsonl gets their sampled "
        "chunk error at each checkpoint (small preset: 0.05)",
    )
    p.add_argument(
        "--history-window",
        choices=["data", "paper"],
        help="naive/ptp window when --history-horizon is unset: data (covers the episodes, "
        "default) or paper (the task's table)",
    )
    p.add_argument(
        "--init-encoder",
        dest="encoder_init",
        metavar="RUN_DIR",
        help="initialise the image encoders from RUN_DIR's trained policy (same cameras, "
        "backbone, width and image size)",
    )
    p.add_argument(
        "--freeze-encoder",
        action="store_true",
        default=None,
        help="keep the image encoders fixed (with --init-encoder: the paper's frozen-encoder "
        "ablation)",
    )
    p.add_argument("--history-horizon", type=float, dest="history_horizon_s")
    p.add_argument("--history-stride", type=float, dest="history_stride_s")
    # Model size overrides (tests and experiments).
    p.add_argument("--backbone", choices=["resnet10", "resnet18", "resnet34"])
    p.add_argument("--encoder-width", type=int)
    p.add_argument("--d-model", type=int)
    p.add_argument("--layers", type=int, dest="n_layers")
    p.add_argument("--heads", type=int, dest="n_heads")
    p.add_argument(
        "--stop-at",
        type=int,
        metavar="STEP",
        help="stop and checkpoint after STEP steps; the LR schedule still follows "
        "--steps (continue with --resume)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    from trainer.checkpoint import NonFiniteError
    from trainer.loop import train

    overrides = {
        k: getattr(args, k)
        for k in (
            "steps",
            "batch_size",
            "latency_s",
            "image_size",
            "chunk",
            "lr",
            "warmup_steps",
            "seed",
            "device",
            "precision",
            "log_every",
            "ckpt_every",
            "num_workers",
            "episode_group",
            "cache_dir",
            "sidecar_dir",
            "history_horizon_s",
            "history_stride_s",
            "prediction",
            "global_cond",
            "ptp_weight",
            "val_fraction",
            "history_window",
            "freeze_encoder",
            "backbone",
            "encoder_width",
            "d_model",
            "n_layers",
            "n_heads",
        )
    }
    if args.threads is not None:
        import torch

        torch.set_num_threads(max(1, args.threads))
    try:
        task = get_task(args.task, args.task_file)
        cfg = make_config(
            args.preset,
            task=task.name,
            method=args.method,
            cameras=tuple(args.cameras) if args.cameras else None,
            encoder_init=str(Path(args.encoder_init).resolve()) if args.encoder_init else None,
            **overrides,
        )
        for name in ("steps", "batch_size", "image_size", "chunk", "log_every", "ckpt_every"):
            if getattr(cfg, name) < 1:
                print(f"bpp-train: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
                return 2
        result = train(args.paths, cfg, task, args.out, resume=args.resume, stop_at=args.stop_at)
    except NonFiniteError as e:
        print(f"bpp-train: stopped: {e}", file=sys.stderr)
        return EXIT_NONFINITE
    except BppError as e:
        print(f"bpp-train: {e}", file=sys.stderr)
        return EXIT_ERROR
    except KeyboardInterrupt:
        print("bpp-train: interrupted; continue with --resume", file=sys.stderr)
        return 130
    if os.environ.get("RANK", "0") == "0":
        print(f"{args.out}: trained to step {result.step}, loss {result.last_loss:.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
