"""`bpp-eval`: closed-loop evaluation of a trained run in its MuJoCo sim task.

Writes RUN_DIR/eval.json (task, method, score, success_rate, 95% intervals, per-episode
results with seeds and detected keyframes, detector settings) and, with --videos K, MP4s
and filmstrips of the first K episodes in RUN_DIR/eval_media/. bpp runs detect keyframes
online: --detector stub (ground truth with optional --detector-fpr/--detector-fnr) or
--detector vlm (a labeler backend: --vlm, then bpp-label's backend flags `--model`,
`--base-url`, `--max-image-side`, `--media-resolution`, `--reasoning-effort`, one shared
declaration, `labeler.flags.BackendFlags`; keys from the environment). The flags are
`EvalFlags`, generated and range-checked by `data_schemas.cli_flags`.

With --offline [DATA...] it scores the run on recorded episodes instead, no simulator
(`trainer.offline.evaluate`; default: the run's own held-out episodes): RUN_DIR/offline_eval.json
and a PNG beside it.

Exit status: 0 evaluated; 1 an error (not a sim task, no checkpoint, detector failure);
2 usage error.
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from data_schemas.cli_flags import (
    add_flags,
    command_parser,
    flag,
    flag_set,
    parse_command,
    shared,
)
from data_schemas.errors import BppError
from data_schemas.files import write_block
from labeler.flags import BackendFlags

# Only the flags' choices and defaults before parsing: torch, MuJoCo and the detectors are
# imported once the arguments are valid, so --help answers at once.
from trainer.evaluation.eval_choices import (
    DEFAULT_EXECUTE_STEPS,
    DEFAULT_KEYFRAME_WINDOW_S,
    DEFAULT_OFFLINE_SAMPLES,
    DEFAULT_SEED,
    DetectorName,
    ShiftName,
)

if TYPE_CHECKING:
    from trainer.evaluation.online_detectors import DetectorSettings

#: The wording of a probability out of range.
PROBABILITY = "{flag} must be a probability within [0, 1], got {value}"


#: The `--offline` argument group: its title and what it says.
OFFLINE = "offline evaluation (no simulator)"
OFFLINE_ABOUT = (
    "--offline scores the run on recorded episodes: the chunk error (action units and\n"
    "action stds), near keyframes vs elsewhere, and how much blanking the memory\n"
    "(keyframes, history window) moves the prediction. Writes RUN_DIR/offline_eval.json\n"
    "(or --out) and a PNG beside it; --seed seeds the sampler's noise."
)


@flag_set
class EvalFlags:
    """What `bpp-eval` was told."""

    #: a bpp-train run folder
    run_dir: Path = flag(Path(), positional=True, metavar="RUN_DIR")
    #: episodes to roll out (default 20)
    episodes: int = flag(20, metavar="N", ge=1)
    #: first episode seed (default {seed}, apart from demo seeds)
    seed: int = flag(DEFAULT_SEED, metavar="S")
    #: online keyframe detector of bpp runs: stub (the sim's ground truth, with
    #: --detector-fpr/--detector-fnr noise) or vlm (a labeler backend: --vlm, --model,
    #: --base-url; keys from the environment); other methods use none (default stub)
    detector: DetectorName = flag("stub")
    #: stub: P(YES | truth NO) (default 0)
    detector_fpr: float = flag(0.0, metavar="P", ge=0, le=1, error=PROBABILITY)
    #: stub: P(NO | truth YES) (default 0)
    detector_fnr: float = flag(0.0, metavar="P", ge=0, le=1, error=PROBABILITY)
    #: seconds from a query to its answer (vlm: added to the measured latency); default:
    #: the run's training latency (bpp-train --latency), the matched setting
    detector_latency: float | None = flag(
        None,
        metavar="S",
        ge=0,
        finite=True,
        error="{flag} must be a finite number of seconds >= 0, got {value}",
    )
    #: seed of the stub's noise (0)
    detector_seed: int = flag(0, metavar="N")
    #: detector queries per second (default: the task's rate, as in labeling)
    detector_rate: float | None = flag(None, metavar="HZ", gt=0)
    #: --detector vlm: the labeler backend, gemini, openai or distilled (alias detector; a
    #: bpp-distill folder as --model) (default openai)
    vlm: str = flag("openai")
    #: vlm model name (default: the backend's)
    model: str = shared(BackendFlags, "model")
    #: vlm server URL, OpenAI-compatible or Gemini (default: the provider's)
    base_url: str | None = shared(BackendFlags, "base_url")
    max_image_side: int | None = shared(BackendFlags, "max_image_side")
    media_resolution: str | None = shared(BackendFlags, "media_resolution")
    reasoning_effort: str | None = shared(BackendFlags, "reasoning_effort")
    #: vlm: seconds per request (60)
    timeout: float = flag(
        60.0,
        metavar="S",
        gt=0,
        finite=True,
        error="{flag} must be a finite number of seconds > 0, got {value}",
    )
    #: control steps per episode (default: the task's horizon)
    max_steps: int | None = flag(None, metavar="N", ge=1)
    #: actions of each chunk run open-loop before re-planning (default: the whole chunk, the
    #: measured best)
    execute_steps: int | None = flag(DEFAULT_EXECUTE_STEPS, metavar="N", ge=1)
    #: histories the demos do not cover (password and ingredient tasks): handover = the
    #: held-out searcher operator makes the first 1-2 presses (inserts 1-2 lemons), then the
    #: policy finishes; freeze = a scripted 2-4 s hold (half the time drifting over a wrong
    #: button, or the bowl) after press (lemon) 1 or 2 of the policy's own rollout (default:
    #: none)
    shift: ShiftName = flag("none")
    #: render size, px (default: the demos')
    image_size: int | None = flag(None, metavar="PX")
    #: save an MP4 and a filmstrip of the first K episodes in RUN_DIR/eval_media/ (default
    #: 0: no media)
    videos: int = flag(0, metavar="K", ge=0)
    #: write every rollout into DIR as an episode file, as bpp-sim record writes demos
    #: (failed ones too, with the ground-truth topic): data for bpp-label and bpp-distill
    #: (default: none written)
    record: Path | None = flag(None, metavar="DIR")
    #: eval JSON path (default RUN_DIR/eval.json)
    out: Path | None = flag(None, metavar="FILE")
    #: torch device: cpu, cuda (default cpu)
    device: str = flag("cpu")
    #: episodes or folders to score; none given: the run's own held-out episodes
    offline: tuple[Path, ...] | None = flag(None, nargs="*", metavar="DATA", group=OFFLINE)
    #: sidecar folder as in bpp-train --sidecars (default: beside DATA's episodes; for
    #: held-out episodes where the run read them)
    sidecars: Path | None = flag(None, metavar="DIR", group=OFFLINE)
    #: sample times scored, evenly spread over the episodes (default {samples})
    samples: int = flag(DEFAULT_OFFLINE_SAMPLES, metavar="N", ge=1, group=OFFLINE)
    #: samples within S seconds of a keyframe count as near it (default {window})
    keyframe_window: float = flag(
        DEFAULT_KEYFRAME_WINDOW_S,
        metavar="S",
        ge=0,
        finite=True,
        error="{flag} must be finite seconds >= 0, got {value}",
        group=OFFLINE,
    )
    #: torch CPU threads (default 1: one small forward pass per chunk runs fastest on one
    #: thread; more threads spin against each other on a loaded machine)
    threads: int = flag(1)

    def detector_settings(self) -> DetectorSettings:
        """The online detector these flags ask for (`trainer.evaluation.online_detectors`)."""
        from trainer.evaluation.online_detectors import DetectorSettings

        return DetectorSettings(
            name=self.detector,
            fpr=self.detector_fpr,
            fnr=self.detector_fnr,
            latency_s=self.detector_latency,
            seed=self.detector_seed,
            vlm=self.vlm,
            model=self.model,
            base_url=self.base_url,
            max_image_side=self.max_image_side,
            media_resolution=self.media_resolution,
            reasoning_effort=self.reasoning_effort,
            timeout_s=self.timeout,
        )


def parser() -> argparse.ArgumentParser:
    p = command_parser(
        "bpp-eval",
        "Closed-loop evaluation of a trained run in its MuJoCo sim task: writes\n"
        "RUN_DIR/eval.json (score, success rate, per-episode results); MP4 videos and\n"
        "filmstrips only with --videos K.",
        raw=True,
        epilog="exit status: 0 ok, 1 error, 2 usage",
    )
    fill = {
        "seed": str(DEFAULT_SEED),
        "samples": str(DEFAULT_OFFLINE_SAMPLES),
        "window": f"{DEFAULT_KEYFRAME_WINDOW_S:g}",
    }
    add_flags(p, EvalFlags, fill=fill, groups={OFFLINE: OFFLINE_ABOUT})
    return p


def _destination_problem(args: EvalFlags) -> str | None:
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
    if args.record is not None:
        targets.append((args.record / "x", f"--record {args.record}", "pick another --record"))
    for path, what, fix in targets:
        if path.is_dir():
            return f"{what}: is a folder; name a file for the results"
        block = write_block(path.parent)
        if block is not None and block.is_file:
            return f"{what}: {block.folder} is a file, not a folder; {fix}"
        if block is not None:
            return f"{what}: cannot write in {block.folder}; {fix}"
    return None


def _offline_problem(args: EvalFlags) -> str | None:
    """Why the --offline flags cannot work, else None (their ranges are the fields')."""
    if args.offline is None:
        return "--sidecars needs --offline" if args.sidecars is not None else None
    if args.videos or args.shift != "none" or args.record is not None:
        return "--videos, --shift and --record need the simulator; drop them with --offline"
    return None


def _reported(work: Callable[[], dict[str, Any]]) -> dict[str, Any] | int:
    """The results document `work` (an evaluation) returns, or the exit status once the
    reason it stopped is printed: 1 for an error, 130 for Ctrl+C (nothing is written then,
    since the results are saved only at the end)."""
    try:
        return work()
    except BppError as e:
        print(f"bpp-eval: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print("bpp-eval: interrupted; nothing written", file=sys.stderr)
        return 130


def _offline(args: EvalFlags) -> int:
    """`bpp-eval RUN --offline [DATA...]`: score the run on recordings, print one line."""
    import torch

    torch.set_num_threads(max(1, args.threads))
    from trainer.offline.evaluate import OfflineSettings, default_out, offline_evaluate

    settings = OfflineSettings(
        data=args.offline or (),
        sidecar_dir=args.sidecars,
        samples=args.samples,
        keyframe_window_s=args.keyframe_window,
        seed=args.seed,
        out=args.out,
        device=args.device,
    )
    doc = _reported(lambda: offline_evaluate(args.run_dir, settings))
    if isinstance(doc, int):
        return doc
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
    args, problem = parse_command(parser(), EvalFlags, argv)
    problem = problem or _offline_problem(args) or _destination_problem(args)
    if problem is not None:
        print(f"bpp-eval: {problem}", file=sys.stderr)
        return 2
    if args.offline is not None:
        return _offline(args)
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(max(1, args.threads))
    from trainer.evaluation.evaluate import EvalSettings, evaluate
    from trainer.evaluation.rollout import RolloutConfig

    settings = EvalSettings(
        episodes=args.episodes,
        seed=args.seed,
        detector=args.detector_settings(),
        rollout=RolloutConfig(
            execute_steps=args.execute_steps,
            max_steps=args.max_steps,
            query_rate_hz=args.detector_rate,
        ),
        image_size=args.image_size,
        shift=args.shift,
        videos=args.videos,
        record=args.record,
        out=args.out,
        device=args.device,
    )
    doc = _reported(lambda: evaluate(args.run_dir, settings)[0])
    if isinstance(doc, int):
        return doc
    lo, hi = doc["score_ci95"]
    print(
        f"{args.run_dir}: {doc['task']} {doc['method']} score {doc['score']:.3f} "
        f"[{lo:.3f}, {hi:.3f}] success {doc['success_rate']:.2f} over {doc['episodes']} "
        f"episodes, shift {doc['shift']['name']} ({doc['wall_s']:.0f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
