"""`bpp-eval`: closed-loop evaluation of a trained run in its MuJoCo sim task.

Writes RUN_DIR/eval.json (task, method, score, success_rate, 95% intervals, per-episode
results with seeds and detected keyframes, detector settings) and, with --videos K, MP4s
and filmstrips of the first K episodes in RUN_DIR/eval_media/. bpp runs detect keyframes
online: --detector stub (ground truth with optional --detector-fpr/--detector-fnr) or
--detector vlm (a labeler backend: --vlm, --model, --base-url; keys from the environment).

Exit status: 0 evaluated; 1 an error (not a sim task, no checkpoint, detector failure);
2 usage error.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from data_schemas.errors import BppError
from trainer.detector import DETECTOR_NAMES, DetectorSettings
from trainer.evaluate import DEFAULT_SEED, EvalSettings
from trainer.rollout import DEFAULT_EXECUTE_STEPS, RolloutConfig


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bpp-eval",
        description=__doc__.split("\n")[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 error, 2 usage",
    )
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a bpp-train run folder")
    p.add_argument("--episodes", type=int, default=20, help="episodes (default 20)")
    p.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        help=f"first episode seed (default {DEFAULT_SEED}, apart from demo seeds)",
    )
    p.add_argument("--detector", choices=DETECTOR_NAMES, default="stub")
    p.add_argument("--detector-fpr", type=float, default=0.0, help="stub: P(YES | truth NO)")
    p.add_argument("--detector-fnr", type=float, default=0.0, help="stub: P(NO | truth YES)")
    p.add_argument(
        "--detector-latency",
        type=float,
        default=None,
        help="seconds from a query to its answer (vlm: added to the measured latency); "
        "default: the run's training latency (bpp-train --latency), the matched setting",
    )
    p.add_argument("--detector-seed", type=int, default=0, help="seed of the stub's noise")
    p.add_argument(
        "--detector-rate",
        type=float,
        help="detector queries per second (default: the task's rate, as in labeling)",
    )
    p.add_argument("--vlm", default="openai", help="vlm detector backend (gemini, openai)")
    p.add_argument("--model", default="", help="vlm model name")
    p.add_argument("--base-url", help="vlm server URL (OpenAI-compatible or Gemini)")
    p.add_argument("--timeout", type=float, default=60.0, help="vlm: seconds per request")
    p.add_argument("--max-steps", type=int, help="control steps per episode (default: horizon)")
    p.add_argument(
        "--execute-steps",
        type=int,
        default=DEFAULT_EXECUTE_STEPS,
        help="actions of each chunk run open-loop before re-planning "
        "(default: the whole chunk, the measured best; see trainer/rollout.py)",
    )
    p.add_argument("--image-size", type=int, help="render size, px (default: the demos')")
    p.add_argument("--videos", type=int, default=0, help="save MP4 + filmstrip of K episodes")
    p.add_argument("--out", type=Path, help="eval JSON path (default RUN_DIR/eval.json)")
    p.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: one small forward pass per chunk runs fastest "
        "on one thread; more threads spin against each other on a loaded machine)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    for name in ("episodes", "execute_steps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            print(f"bpp-eval: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    if args.detector_rate is not None and args.detector_rate <= 0:
        print("bpp-eval: --detector-rate must be positive", file=sys.stderr)
        return 2
    if args.max_steps is not None and args.max_steps < 1:
        print("bpp-eval: --max-steps must be at least 1", file=sys.stderr)
        return 2
    if args.videos < 0:
        print("bpp-eval: --videos must not be negative", file=sys.stderr)
        return 2
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(max(1, args.threads))
    from trainer.evaluate import evaluate

    settings = EvalSettings(
        episodes=args.episodes,
        seed=args.seed,
        detector=DetectorSettings(
            name=args.detector,
            fpr=args.detector_fpr,
            fnr=args.detector_fnr,
            latency_s=args.detector_latency,
            seed=args.detector_seed,
            vlm=args.vlm,
            model=args.model,
            base_url=args.base_url,
            timeout_s=args.timeout,
        ),
        rollout=RolloutConfig(
            execute_steps=args.execute_steps,
            max_steps=args.max_steps,
            query_rate_hz=args.detector_rate,
        ),
        image_size=args.image_size,
        videos=args.videos,
        out=args.out,
        device=args.device,
    )
    try:
        doc, _ = evaluate(args.run_dir, settings)
    except BppError as e:
        print(f"bpp-eval: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bpp-eval: interrupted; nothing written", file=sys.stderr)
        return 130
    lo, hi = doc["score_ci95"]
    print(
        f"{args.run_dir}: {doc['task']} {doc['method']} score {doc['score']:.3f} "
        f"[{lo:.3f}, {hi:.3f}] success {doc['success_rate']:.2f} over {doc['episodes']} "
        f"episodes ({doc['wall_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
