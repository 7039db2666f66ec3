"""Distilled keyframe detectors on recorded sim tasks, scored against ground truth.

For each sim task: record N expert demos (bpp-sim, once), label them with the stub (ground
truth), distill a detector (bpp-distill's `distill`, held-out split by episode), then label
the held-out episodes with three detectors through the labeler engine and score each against
the ground-truth edges (labeler.scoring): the stub (the baseline, measured in this process),
a noisy stub (5% false positives, 10% false negatives: VLM-like errors), and the distilled
detector. Ratios are against the stub. Writes docs/distill.md.

    MUJOCO_GL=egl .venv/bin/python benchmarks/distill_report.py [--episodes 10] [--steps 400]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from data_schemas.readers import discover
from data_schemas.tasks import get_task
from labeler import scoring
from labeler.cli import main as label_main
from labeler.score_cli import Variant, detection_of, run_variant
from labeler.scoring import ground_truth_of
from trainer.distill.artifact import CONFIG, DetectorSpec
from trainer.distill.evaluate import HeldOut
from trainer.distill.train import DistillConfig, DistillResult, distill

#: False-positive and false-negative rates of the noisy stub (a stand-in for VLM errors).
NOISE = (0.05, 0.1)
TASKS = ("fixed_password", "variable_password", "ingredient_insertion", "drawer_search")


@dataclass(frozen=True)
class Row:
    task: str
    variant: str
    score: scoring.Score
    ms_per_query: float
    episodes: int


def record(task: str, eps: Path, n: int, size: int) -> None:
    from sim.cli import main as sim_main

    if len(list(eps.glob("*.mcap"))) >= n:
        return
    if sim_main(["record", task, str(eps), "-n", str(n), "--image-size", str(size)]) != 0:
        sys.exit(f"recording {task} failed")


def score_variant(
    task_name: str, v: Variant, items: list[tuple[Path, Path]], tmp: Path, tag: str
) -> tuple[scoring.Score, float]:
    task = get_task(task_name)
    out = tmp / tag
    t0 = time.perf_counter()
    errors = run_variant(v, items, out, None, concurrency=8)
    wall = time.perf_counter() - t0
    if errors:
        sys.exit(f"{tag}: {errors}")
    counts = []
    n_queries = 0
    for ep, root in items:
        from data_schemas import sidecar as sc

        det = detection_of(sc.sidecar_path(ep, v.task.name, out, root), v.task)
        counts.append(scoring.episode_counts(det, ground_truth_of(ep, task), 1.0))
        n_queries += len(det.answers)
    return scoring.overall(counts), 1000.0 * wall / max(1, n_queries)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS))
    ap.add_argument("--episodes", type=int, default=10)
    ap.add_argument("--image-size", type=int, default=64, help="recorded and detector px")
    ap.add_argument("--steps", type=int, default=400)
    ap.add_argument("--work", type=Path, default=Path("out/distill_report"))
    ap.add_argument("--doc", type=Path, default=Path("docs/distill.md"))
    ap.add_argument(
        "--eval-run",
        type=Path,
        help="a bpp-train run of one of the tasks: also "
        "run bpp-eval with the stub at 3 s, the stub at the detector's latency, "
        "and the distilled detector",
    )
    ap.add_argument("--eval-episodes", type=int, default=2)
    ap.add_argument("--reuse", action="store_true", help="keep detectors already trained in --work")
    ap.add_argument("--eval-max-steps", type=int, help="control steps per eval episode")
    return ap


def main() -> int:
    args = _parser().parse_args()
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(1)
    rows: list[Row] = []
    training: dict[str, dict[str, Any]] = {}
    for name in args.tasks:
        task_rows, training[name] = report_task(name, args)
        rows += task_rows
    loop: list[dict[str, Any]] = []
    if args.eval_run is not None:
        loop = closed_loop(args.eval_run, args, training)
    text = render(rows, training, args, loop)
    print(text)
    args.doc.parent.mkdir(parents=True, exist_ok=True)
    args.doc.write_text(text)
    (args.work / "distill_report.json").write_text(
        json.dumps(
            [
                {
                    "task": r.task,
                    "variant": r.variant,
                    "ms_per_query": r.ms_per_query,
                    **r.score.to_json(),
                }
                for r in rows
            ],
            indent=1,
        )
    )
    return 0


def report_task(name: str, args: argparse.Namespace) -> tuple[list[Row], dict[str, Any]]:
    """Record and stub-label `name`'s demos, distill a detector from the stub and one from
    a noisy stub, and score the four labelers on the held-out episodes: (rows, training
    summary)."""
    task = get_task(name)
    eps = args.work / name / "eps"
    record(name, eps, args.episodes, args.image_size)
    if label_main([str(eps), "--task", name, "-q", "--no-cache"]) != 0:
        sys.exit(f"stub labeling of {name} failed")
    items = [(p, eps) for p in discover([eps])]
    det_dir = args.work / name / "detector"
    cfg = DistillConfig(steps=args.steps, image_size=args.image_size, val_fraction=0.3)
    if args.reuse and (det_dir / CONFIG).exists():
        res = reused(det_dir, eps)
    else:
        res = distill(items, task, det_dir, cfg, log=lambda s: print(f"  {s}"))
    # The same distillation from a noisy teacher (the noisy stub's labels, written to
    # a separate folder): does the student inherit the teacher's errors?
    noisy_labels = args.work / name / "noisy_labels"
    noisy_argv = [str(eps), "--task", name, "-q", "--no-cache", "--out", str(noisy_labels)]
    noisy_argv += ["--stub-fpr", str(NOISE[0]), "--stub-fnr", str(NOISE[1])]
    if label_main(noisy_argv) != 0:
        sys.exit(f"noisy stub labeling of {name} failed")
    noisy_dir = args.work / name / "detector_noisy"
    if args.reuse and (noisy_dir / CONFIG).exists():
        res_n = reused(noisy_dir, eps)
    else:
        res_n = distill(items, task, noisy_dir, cfg, noisy_labels, log=lambda s: None)
    assert {r.path.name for r in res_n.val} == {r.path.name for r in res.val}
    held = {p.name for p in (r.path for r in res.val)}
    val_items = [(p, r) for p, r in items if p.name in held]
    training = {
        "train_episodes": res.train_episodes,
        "held_out": res.val_episodes,
        "train_queries": res.train_queries,
        "train_s": res.spec.training["train_s"],
        "ms_model": res.ms_per_query,
    }
    variants = [
        ("stub (ground truth)", Variant("stub", task, "stub")),
        (
            "noisy stub 5%/10%",
            Variant("noisy", task, "stub", stub_fpr=NOISE[0], stub_fnr=NOISE[1]),
        ),
        ("distilled (stub teacher)", Variant("det", task, "detector", model=str(det_dir))),
        (
            "distilled (noisy teacher)",
            Variant("det_n", task, "detector", model=str(noisy_dir)),
        ),
    ]
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for k, (label, v) in enumerate(variants):
            sc_, ms = score_variant(name, v, val_items, Path(tmp), f"v{k}")
            rows.append(Row(name, label, sc_, ms, len(val_items)))
            print(f"{name:22s} {label:20s} F1 {sc_.f1:.2f}  {ms:.2f} ms/query")
    return rows, training


def reused(det_dir: Path, eps: Path) -> DistillResult:
    """A detector trained earlier, as far as this report needs it (split, sizes, latency)."""
    spec = DetectorSpec.from_json(json.loads((det_dir / CONFIG).read_text()), str(det_dir))
    t = spec.training
    val = tuple(
        HeldOut(eps / n, "ground-truth", scoring.Counts(), None) for n in t["held_out_episodes"]
    )
    return DistillResult(
        spec,
        det_dir,
        len(t["train_episodes"]),
        len(val),
        t["train_queries"],
        val,
        (),
        float(t["ms_per_query"]),
    )


def closed_loop(
    run: Path, args: argparse.Namespace, training: dict[str, dict[str, Any]]
) -> list[dict[str, Any]]:
    """bpp-eval of `run` with three detectors; rows of (label, score, success, latency)."""
    from trainer.eval_cli import main as eval_main

    cfg = json.loads((run / "config.json").read_text())
    name = cfg["task"]
    det_dir = args.work / name / "detector"
    lat_s = float(training[name]["ms_model"]) / 1000.0
    configs = [
        ("stub, latency 3 s", ["--detector", "stub", "--detector-latency", "3"]),
        (
            f"stub, latency {lat_s * 1000:.0f} ms (the detector's model time)",
            ["--detector", "stub", "--detector-latency", f"{lat_s:.4f}"],
        ),
        (
            "distilled detector (measured latency)",
            ["--detector", "vlm", "--vlm", "distilled", "--model", str(det_dir)],
        ),
    ]
    rows = []
    for k, (label, extra) in enumerate(configs):
        out = args.work / f"eval_{name}_{k}.json"
        argv = [str(run), "--episodes", str(args.eval_episodes), "--out", str(out), *extra]
        if args.eval_max_steps:
            argv += ["--max-steps", str(args.eval_max_steps)]
        if eval_main(argv) != 0:
            sys.exit(f"bpp-eval {label} failed")
        doc = json.loads(out.read_text())
        kfs = [len(r["keyframes"]) for r in doc["results"]]
        rows.append(
            {
                "task": name,
                "method": doc.get("method", cfg.get("method")),
                "detector": label,
                "episodes": len(doc["results"]),
                "score": doc["score"],
                "score_ci95": doc["score_ci95"],
                "success_rate": doc["success_rate"],
                "keyframes_per_episode": sum(kfs) / max(1, len(kfs)),
                "policy_step": doc.get("policy_step"),
            }
        )
        print(f"closed loop {label}: score {doc['score']:.3f}")
    return rows


def findings(rows: list[Row]) -> str:
    """One factual sentence per comparison, from the rows."""
    by: dict[str, dict[str, Row]] = {}
    for r in rows:
        by.setdefault(r.task, {})[r.variant] = r
    n = len(by)
    clean = sum(v["distilled (stub teacher)"].score.f1 >= 0.99 for v in by.values())
    beat = sum(
        v["distilled (noisy teacher)"].score.f1 > v["noisy stub 5%/10%"].score.f1
        for v in by.values()
    )
    tie = sum(
        v["distilled (noisy teacher)"].score.f1 == v["noisy stub 5%/10%"].score.f1
        for v in by.values()
    )
    fp = sum(v["distilled (noisy teacher)"].score.counts.fp for v in by.values())
    fn = sum(v["distilled (noisy teacher)"].score.counts.fn for v in by.values())
    return (
        f"Distilled from the ground truth, the detector reproduces it (held-out F1 >= 0.99) on "
        f"{clean} of {n} tasks. Distilled from the noisy teacher, its held-out F1 is above "
        f"the noisy teacher's own on {beat} of {n} tasks (equal on {tie}), with {fp} false "
        f"and {fn} missed edges left over all tasks: the stub's flips are independent per "
        "query, so they partly average out in training. A VLM's errors are systematic (the "
        "same confusing view fools it every time), and a student will learn those."
    )


def _f(v: float | None, d: int = 2) -> str:
    return "-" if v is None else f"{v:.{d}f}"


def render(
    rows: list[Row],
    training: dict[str, dict[str, Any]],
    args: argparse.Namespace,
    loop: list[dict[str, Any]],
) -> str:
    base = {r.task: r for r in rows if r.variant.startswith("stub")}
    lines = [
        "| task | detector | held-out eps | tp/fp/fn | P | R | F1 | F1 / stub | onset offset s | "
        "query agreement | ms/query (labeling) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = base[r.task].score.f1
        lines.append(
            f"| {r.task} | {r.variant} | {r.episodes} | "
            f"{r.score.counts.tp}/{r.score.counts.fp}/{r.score.counts.fn} | "
            f"{_f(r.score.precision)} | "
            f"{_f(r.score.recall)} | {_f(r.score.f1)} | {_f(r.score.f1 / b if b else None)} | "
            f"{_f(r.score.mean_offset_s, 3)} | {_f(r.score.agreement, 3)} | {r.ms_per_query:.2f} |"
        )
    tr = [
        "| task | train episodes | held-out | train queries | train s (CPU, 1 thread) | "
        "model ms/query (batch 1) |",
        "|---|---|---|---|---|---|",
    ]
    for name, t in training.items():
        tr.append(
            f"| {name} | {t['train_episodes']} | {t['held_out']} | {t['train_queries']} | "
            f"{t['train_s']} | {float(t['ms_model']):.1f} |"
        )
    if loop:
        cl = [
            f"`bpp-eval {args.eval_run}` ({loop[0]['method']}, {loop[0]['task']}, policy step "
            f"{loop[0]['policy_step']}), {args.eval_episodes} episodes per row"
            + (f", at most {args.eval_max_steps} control steps" if args.eval_max_steps else "")
            + ", same seeds:",
            "",
            "| detector | episodes | score | score 95% CI | success | keyframes/episode |",
            "|---|---|---|---|---|---|",
        ]
        for e in loop:
            lo, hi = e["score_ci95"]
            cl.append(
                f"| {e['detector']} | {e['episodes']} | {e['score']:.3f} | "
                f"[{lo:.2f}, {hi:.2f}] | {e['success_rate']:.2f} | "
                f"{e['keyframes_per_episode']:.1f} |"
            )
        cl += [
            "",
            "Same episode seeds in every row, so the rows differ only by the detector. With this "
            "few episodes the intervals overlap: read it as a check that the distilled detector "
            "runs in the loop at its real latency, not as a ranking. The detector was trained "
            "on expert demos; states the policy reaches and the expert does not (a button half "
            "pressed) are outside what it has seen. It found fewer keyframes per episode than "
            "the stub, consistent with missed presses there, but eval.json keeps no per-query "
            "ground truth, so that is not measured here. Both latencies are below one 50 Hz "
            "control step, so answers are used at the next step either way.",
        ]
        closed = "\n".join(cl)
    else:
        closed = CLOSED_LEFT
    repro = f"--tasks {' '.join(args.tasks)} --episodes {args.episodes} --steps {args.steps}"
    if args.eval_run is not None:
        repro += f" --eval-run {args.eval_run} --eval-episodes {args.eval_episodes}"
    return DOC.format(
        repro=repro,
        closed=closed,
        findings=findings(rows),
        table="\n".join(lines),
        training="\n".join(tr),
        episodes=args.episodes,
        size=args.image_size,
        steps=args.steps,
    )


DOC = """# Distilled keyframe detectors

`bpp-distill` trains a small pair-frame classifier (one ResNet-10 trunk per camera, width 16,
shared by the previous and current frame; head on [current, current - previous] pooled
features) on a task's labeled queries, and the result answers queries as a labeler backend
(`bpp-label ... --vlm distilled --model DIR`) or online (`trainer.distill.load_detector`).
`bpp-label score` measures any detector against reviewed labels or sim ground truth.

## Usage

```
# score the VLM's keyframes against a person's review, or against sim ground truth
bpp-label score episodes/ --task T [--against reviewed|ground-truth] [--tau 1] [--json s.json]
# compare prompts, models and detectors on the same episodes (cached, real sidecars untouched)
bpp-label score episodes/ --task T --compare prompts/v2.toml --compare gemini:gemini-2.5-flash \\
    --compare detector:detectors/T --compare "label=low-rate,rate=0.5"
# distill, then label with the detector like with any backend
bpp-distill episodes/ --task T --out detectors/T [--steps 400] [--image-size 64]
bpp-label episodes/ --task T --vlm distilled --model detectors/T
# closed loop, through the labeler backend (latency = measured + --detector-latency)
bpp-eval RUN --detector vlm --vlm distilled --model detectors/T
```

Matching is one-to-one within ±tau: a greedy scan in time order, which is a maximum
matching here because every keyframe has the same window (checked against brute force in
tests/labeler/test_scoring.py). Precision is 1 with no detections, recall 1 with no
reference edges; overall scores are micro-averaged. Against `reviewed`, the detector is the
rising edges of the sidecar's query answers (the VLM before review) and the reference the
reviewed keyframes; per-query agreement needs a reference phi, so it is reported for
ground truth and, in `--compare` runs, for `accepted` sidecars (whose answers the person
kept), not for `edited` ones. The detector ignores the prompt text; the response cache keys
on it, and on the detector's weights sha256.

In Python (online use): `from trainer.distill import load_detector`;
`det = load_detector(Path("detectors/T"))`; `v = det.predict(current, previous,
jpeg_quality=90)` with camera topic -> (H, W, 3) uint8 RGB frames; `v.yes`, `v.p_yes`,
`v.latency_s` (wall time of the call).

## Sim tasks: distilled detector vs ground truth

{episodes} expert demos per task at {size} px, labeled by the stub (the ground-truth signal
at the task's query rate: the teacher), {steps} training steps on the CPU, about 30% of the
episodes held out by episode. Every row labels the *held-out* episodes through the labeler
engine and scores them against the ground-truth rising edges (one-to-one matching within
±1 s; precision/recall/F1 micro-averaged over episodes; onset offset = detected - reference;
agreement = per-query answers vs the 50 Hz ground truth). The noisy stub flips 5% of NO
answers and 10% of YES answers, a stand-in for a VLM's errors; "distilled (noisy teacher)"
is the same distillation trained on the noisy stub's labels instead of the ground truth.
ms/query is the labeler's wall time per query in one process (engine, episode hashing, JPEG
decoding and the model, 2 shared CPU cores), so it is mostly overhead for the stub.

{table}

Training:

{training}

{findings}

Caveats: three held-out episodes per task (6-21 reference edges), so one edge moves F1 by
several points; the sim renders are clean and repeatable, much easier than real cameras.
The distilled detector learns the teacher's signal from the wrist camera
alone, so its scores are bounded by what that camera shows at {size} px; the teacher here is
perfect (the stub), so with a real VLM teacher expect the VLM's own errors on top. It answers
in milliseconds per query on a CPU, against the paper's 3-5 s per VLM query, which is what
makes it usable online at near-zero latency.

## Closed loop

{closed}

Reproduce: `MUJOCO_GL=egl .venv/bin/python benchmarks/distill_report.py {repro}` (episodes
and detectors go to out/distill_report/; `--reuse` keeps detectors trained before).
"""


CLOSED_LEFT = """Not run here (pass --eval-run RUN). `bpp-eval RUN --detector vlm --vlm distilled
--model DIR` uses the detector through its labeler backend with its measured latency (plus
`--detector-latency`); compare it against `--detector stub --detector-latency 3`."""


if __name__ == "__main__":
    sys.exit(main())
