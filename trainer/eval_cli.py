"""`bpp-eval`: closed-loop evaluation of a trained run in its MuJoCo sim task.

Writes RUN_DIR/eval.json (task, method, score, success_rate, 95% intervals, per-episode
results with seeds and detected keyframes, detector settings) and, with --videos K, MP4s
and filmstrips of the first K episodes in RUN_DIR/eval_media/. bpp runs detect keyframes
online: --detector stub (ground truth with optional --detector-fpr/--detector-fnr) or
--detector vlm (a labeler backend: --vlm, --model, --base-url; keys from the environment).

With --offline [DATA...] it scores the run on recorded episodes instead, no simulator
(`trainer.offline_eval`; default: the run's own held-out episodes): RUN_DIR/offline_eval.json
and a PNG beside it.

Exit status: 0 evaluated; 1 an error (not a sim task, no checkpoint, detector failure);
2 usage error.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

from data_schemas.cli_flags import add_version
from data_schemas.errors import BppError

# Only the flags' choices and defaults before parsing: torch, MuJoCo and the detectors are
# imported once the arguments are valid, so --help answers at once.
from trainer.eval_choices import (
    DEFAULT_EXECUTE_STEPS,
    DEFAULT_KEYFRAME_WINDOW_S,
    DEFAULT_OFFLINE_SAMPLES,
    DEFAULT_SEED,
    DETECTOR_NAMES,
    SHIFTS,
)


def parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="bpp-eval",
        description="Closed-loop evaluation of a trained run in its MuJoCo sim task: writes\n"
        "RUN_DIR/eval.json (score, success rate, per-episode results); MP4 videos and\n"
        "filmstrips only with --videos K.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="exit status: 0 ok, 1 error, 2 usage",
    )
    add_version(p)
    p.add_argument("run_dir", type=Path, metavar="RUN_DIR", help="a bpp-train run folder")
    p.add_argument(
        "--episodes", type=int, default=20, metavar="N", help="episodes to roll out (default 20)"
    )
    p.add_argument(
        "--seed",
        type=int,
        default=DEFAULT_SEED,
        metavar="S",
        help=f"first episode seed (default {DEFAULT_SEED}, apart from demo seeds)",
    )
    p.add_argument(
        "--detector",
        choices=DETECTOR_NAMES,
        default="stub",
        help="online keyframe detector of bpp runs: stub (the sim's ground truth, with "
        "--detector-fpr/--detector-fnr noise) or vlm (a labeler backend: --vlm, --model, "
        "--base-url; keys from the environment); other methods use none (default stub)",
    )
    p.add_argument(
        "--detector-fpr",
        type=float,
        default=0.0,
        metavar="P",
        help="stub: P(YES | truth NO) (default 0)",
    )
    p.add_argument(
        "--detector-fnr",
        type=float,
        default=0.0,
        metavar="P",
        help="stub: P(NO | truth YES) (default 0)",
    )
    p.add_argument(
        "--detector-latency",
        type=float,
        default=None,
        metavar="S",
        help="seconds from a query to its answer (vlm: added to the measured latency); "
        "default: the run's training latency (bpp-train --latency), the matched setting",
    )
    p.add_argument(
        "--detector-seed", type=int, default=0, metavar="N", help="seed of the stub's noise (0)"
    )
    p.add_argument(
        "--detector-rate",
        type=float,
        metavar="HZ",
        help="detector queries per second (default: the task's rate, as in labeling)",
    )
    p.add_argument(
        "--vlm",
        default="openai",
        help="--detector vlm: the labeler backend, gemini, openai or detector (a bpp-distill "
        "folder as --model) (default openai)",
    )
    p.add_argument("--model", default="", help="vlm model name (default: the backend's)")
    p.add_argument(
        "--base-url",
        metavar="URL",
        help="vlm server URL, OpenAI-compatible or Gemini (default: the provider's)",
    )
    p.add_argument(
        "--timeout", type=float, default=60.0, metavar="S", help="vlm: seconds per request (60)"
    )
    p.add_argument(
        "--max-steps",
        type=int,
        metavar="N",
        help="control steps per episode (default: the task's horizon)",
    )
    p.add_argument(
        "--execute-steps",
        type=int,
        default=DEFAULT_EXECUTE_STEPS,
        metavar="N",
        help="actions of each chunk run open-loop before re-planning "
        "(default: the whole chunk, the measured best)",
    )
    p.add_argument(
        "--shift",
        choices=SHIFTS,
        default="none",
        help="histories the demos do not cover (password tasks): handover = the held-out "
        "searcher operator makes the first 1-2 presses, then the policy finishes; freeze = "
        "a scripted 2-4 s hold (half the time drifting over a wrong button) after press 1 "
        "or 2 of the policy's own rollout (default: none)",
    )
    p.add_argument(
        "--image-size", type=int, metavar="PX", help="render size, px (default: the demos')"
    )
    p.add_argument(
        "--videos",
        type=int,
        default=0,
        metavar="K",
        help="save an MP4 and a filmstrip of the first K episodes in RUN_DIR/eval_media/ "
        "(default 0: no media)",
    )
    p.add_argument(
        "--out", type=Path, metavar="FILE", help="eval JSON path (default RUN_DIR/eval.json)"
    )
    p.add_argument("--device", default="cpu", help="torch device: cpu, cuda (default cpu)")
    off = p.add_argument_group(
        "offline evaluation (no simulator)",
        "--offline scores the run on recorded episodes: the chunk error (action units and\n"
        "action stds), near keyframes vs elsewhere, and how much blanking the memory\n"
        "(keyframes, history window) moves the prediction. Writes RUN_DIR/offline_eval.json\n"
        "(or --out) and a PNG beside it; --seed seeds the sampler's noise.",
    )
    off.add_argument(
        "--offline",
        nargs="*",
        type=Path,
        metavar="DATA",
        help="episodes or folders to score; none given: the run's own held-out episodes",
    )
    off.add_argument(
        "--sidecars",
        type=Path,
        metavar="DIR",
        help="sidecar folder as in bpp-train --sidecars (default: beside DATA's episodes; "
        "for held-out episodes where the run read them)",
    )
    off.add_argument(
        "--samples",
        type=int,
        default=DEFAULT_OFFLINE_SAMPLES,
        metavar="N",
        help="sample times scored, evenly spread over the episodes (default "
        f"{DEFAULT_OFFLINE_SAMPLES})",
    )
    off.add_argument(
        "--keyframe-window",
        type=float,
        default=DEFAULT_KEYFRAME_WINDOW_S,
        metavar="S",
        help="samples within S seconds of a keyframe count as near it (default "
        f"{DEFAULT_KEYFRAME_WINDOW_S:g})",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch CPU threads (default 1: one small forward pass per chunk runs fastest "
        "on one thread; more threads spin against each other on a loaded machine)",
    )
    return p


def _number_problem(args: argparse.Namespace) -> str | None:
    """Why a detector number flag cannot work (NaN, infinite, out of range), else None."""
    latency = args.detector_latency
    if latency is not None and not (math.isfinite(latency) and latency >= 0):
        return f"--detector-latency must be a finite number of seconds >= 0, got {latency}"
    for flag, p in (("--detector-fpr", args.detector_fpr), ("--detector-fnr", args.detector_fnr)):
        if not 0.0 <= p <= 1.0:
            return f"{flag} must be a probability within [0, 1], got {p}"
    if not (math.isfinite(args.timeout) and args.timeout > 0):
        return f"--timeout must be a finite number of seconds > 0, got {args.timeout}"
    return None


def _destination_problem(args: argparse.Namespace) -> str | None:
    """Why eval.json (--out, else RUN_DIR/eval.json) or RUN_DIR/eval_media cannot be
    written, checked before any rollout (so no evaluation is run only to be lost), else
    None. A RUN_DIR that is not a folder is left to the evaluation to report."""
    run = args.run_dir
    targets: list[tuple[Path, str, str]] = []  # (file to write, what it is, the fix)
    if args.out is not None:
        targets.append((args.out, f"--out {args.out}", "pick another --out"))
    elif run.is_dir():
        name = "offline_eval.json" if args.offline is not None else "eval.json"
        targets.append((run / name, f"{run / name}", "pass --out FILE"))
    if args.videos > 0 and run.is_dir():
        targets.append((run / "eval_media" / "x", f"{run / 'eval_media'}", "drop --videos"))
    for path, what, fix in targets:
        if path.is_dir():
            return f"{what}: is a folder; name a file for the results"
        folder = path.parent
        while not folder.exists() and folder != folder.parent:
            folder = folder.parent
        if not folder.is_dir():
            return f"{what}: {folder} is a file, not a folder; {fix}"
        if not os.access(folder, os.W_OK | os.X_OK):
            return f"{what}: cannot write in {folder}; {fix}"
    return None


def _offline_problem(args: argparse.Namespace) -> str | None:
    """Why the --offline flags cannot work, else None."""
    if args.offline is None:
        return "--sidecars needs --offline" if args.sidecars is not None else None
    if args.samples < 1:
        return "--samples must be at least 1"
    if not (math.isfinite(args.keyframe_window) and args.keyframe_window >= 0):
        return f"--keyframe-window must be finite seconds >= 0, got {args.keyframe_window}"
    if args.videos or args.shift != "none":
        return "--videos and --shift need the simulator; drop them with --offline"
    return None


def _offline(args: argparse.Namespace) -> int:
    """`bpp-eval RUN --offline [DATA...]`: score the run on recordings, print one line."""
    import torch

    torch.set_num_threads(max(1, args.threads))
    from trainer.offline_eval import OfflineSettings, default_out, offline_evaluate

    settings = OfflineSettings(
        data=tuple(args.offline),
        sidecar_dir=args.sidecars,
        samples=args.samples,
        keyframe_window_s=args.keyframe_window,
        seed=args.seed,
        out=args.out,
        device=args.device,
    )
    try:
        doc = offline_evaluate(args.run_dir, settings)
    except BppError as e:
        print(f"bpp-eval: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bpp-eval: interrupted; nothing written", file=sys.stderr)
        return 130
    print(_offline_line(doc, args.out or default_out(args.run_dir)))
    return 0


def _offline_line(doc: dict[str, Any], out: Path) -> str:
    """The one line `bpp-eval --offline` prints: the chunk error, near vs elsewhere, the
    memory probe and where the results are."""

    def num(v: float | None, fmt: str = ".3g") -> str:
        return "n/a" if v is None else format(v, fmt)

    ce, kf, mp = doc["chunk_error"], doc["keyframes"], doc["memory_probe"]
    probe = (
        f"blanking the {mp['removed']} moves the chunk {num(mp['change_std'])} std "
        f"(error then {num(mp['blanked_error']['mae_std'])} std)"
        if mp["removed"] != "nothing"
        else "no memory to blank"
    )
    return (
        f"{doc['run_dir']}: {doc['method']} on {len(doc['episodes'])} {doc['source']} "
        f"episodes, {doc['samples']} samples: chunk MAE {num(ce['mae'])} "
        f"({num(ce['mae_std'])} std); within {kf['window_s']:g} s of a keyframe "
        f"{num(kf['near']['mae_std'])} std, elsewhere {num(kf['elsewhere']['mae_std'])}; "
        f"{probe} -> {out}, {out.with_suffix('.png').name}"
    )


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    for name in ("episodes", "execute_steps"):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            print(f"bpp-eval: --{name.replace('_', '-')} must be at least 1", file=sys.stderr)
            return 2
    if args.detector_rate is not None and not args.detector_rate > 0:  # NaN too
        print("bpp-eval: --detector-rate must be positive", file=sys.stderr)
        return 2
    if args.max_steps is not None and args.max_steps < 1:
        print("bpp-eval: --max-steps must be at least 1", file=sys.stderr)
        return 2
    if args.videos < 0:
        print("bpp-eval: --videos must not be negative", file=sys.stderr)
        return 2
    problem = _number_problem(args) or _offline_problem(args) or _destination_problem(args)
    if problem is not None:
        print(f"bpp-eval: {problem}", file=sys.stderr)
        return 2
    if args.offline is not None:
        return _offline(args)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(max(1, args.threads))
    from trainer.detector import DetectorSettings
    from trainer.evaluate import EvalSettings, evaluate
    from trainer.rollout import RolloutConfig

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
        shift=args.shift,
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
        f"episodes, shift {doc['shift']['name']} ({doc['wall_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
