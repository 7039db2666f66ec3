"""BPP's closed-loop score against detector false negatives, false positives and latency.

Evaluation only, on an already trained bpp run (default: the sim table's variable_password
run): one bpp-eval per setting, each varying one of --detector-fnr, --detector-fpr and
--detector-latency from the noise-free baseline (measured in the same sweep, same seeds).
Writes docs/robustness.md, docs/robustness.json and docs/robustness.png.

    python benchmarks/robustness.py --run runs/sim_table/cpu/variable_password/bpp
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_RUN = ROOT / "runs" / "sim_table" / "cpu" / "variable_password" / "bpp"
FLAG = {"fnr": "--detector-fnr", "fpr": "--detector-fpr", "latency": "--detector-latency"}


def _floats(s: str) -> list[float]:
    return [float(v) for v in s.split(",") if v]


def evaluate_point(
    run: Path, axis: str, value: float, episodes: int, out: Path, extra: list[str]
) -> dict[str, Any]:
    """One bpp-eval with `axis` set to `value` (the others at 0); returns its eval JSON."""
    path = out / f"{axis}_{value:g}.json"
    cmd = [sys.executable, "-m", "trainer.eval_cli", str(run), "--episodes", str(episodes)]
    cmd += ["--threads", "1", "--out", str(path), *extra]
    if axis != "baseline":
        cmd += [FLAG[axis], f"{value:g}"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    t0 = time.perf_counter()
    with open(out / f"{axis}_{value:g}.log", "w") as log:
        rc = subprocess.call(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    if rc != 0:
        return {"axis": axis, "value": value, "error": f"bpp-eval exit {rc}"}
    doc = json.loads(path.read_text())
    kfs = [len(r["keyframes"]) for r in doc["results"]]
    print(f"{axis:8s} {value:6g}  score {doc['score']:.3f}  ({time.perf_counter() - t0:.0f} s)")
    return {
        "axis": axis,
        "value": value,
        "score": doc["score"],
        "score_ci95": doc["score_ci95"],
        "success_rate": doc["success_rate"],
        "success_ci95": doc["success_ci95"],
        "keyframes_per_episode": sum(kfs) / max(1, len(kfs)),
        "wall_s": doc["wall_s"],
    }


def markdown(points: list[dict[str, Any]], run: Path, episodes: int, cmd: str) -> str:
    base = next(p for p in points if p["axis"] == "baseline")
    lines = [
        "# BPP robustness to keyframe-detector errors and latency",
        "",
        f"Reproduce: `{cmd}`",
        "",
        f"Run `{run.relative_to(ROOT) if run.is_relative_to(ROOT) else run}`, {episodes} "
        "episodes per setting (seeds from 100000, the same for every setting), stub "
        "detector; one setting varied at a time from the noise-free baseline, whose "
        "latency is bpp-eval's default (the run's training Delta). Ratio = score / "
        "baseline score (measured in this sweep).",
        "",
        "| setting | success [95% CI] | score [95% CI] | ratio vs baseline | keyframes / episode |",
        "|---|---|---|---|---|",
    ]
    for p in points:
        name = "baseline (no noise, the run's latency)" if p["axis"] == "baseline" else (
            f"{p['axis']} = {p['value']:g}" + (" s" if p["axis"] == "latency" else "")
        )  # fmt: skip
        if "error" in p:
            lines.append(f"| {name} | {p['error']} | | | |")
            continue
        ratio = f"{p['score'] / base['score']:.2f}x" if base.get("score") else "n/a"
        lo, hi = p["score_ci95"]
        slo, shi = p["success_ci95"]
        lines.append(
            f"| {name} | {p['success_rate']:.2f} [{slo:.2f}, {shi:.2f}] | {p['score']:.3f} "
            f"[{lo:.2f}, {hi:.2f}] | {ratio} | {p['keyframes_per_episode']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot(points: list[dict[str, Any]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    base = next(p for p in points if p["axis"] == "baseline")
    fig, axes = plt.subplots(1, 3, figsize=(10, 3.2), sharey=True)
    for ax, axis, label in zip(
        axes,
        ("fnr", "fpr", "latency"),
        ("false-negative rate", "false-positive rate", "latency (s)"),
        strict=True,
    ):
        varied = [p for p in points if p["axis"] == axis and "error" not in p]
        pts = [base, *sorted(varied, key=lambda p: p["value"])]
        xs = [0.0 if p is base else p["value"] for p in pts]
        ys = [p["score"] for p in pts]
        err = [
            [p["score"] - p["score_ci95"][0] for p in pts],
            [p["score_ci95"][1] - p["score"] for p in pts],
        ]
        ax.errorbar(xs, ys, yerr=err, marker="o", capsize=3)
        ax.set_xlabel(label)
        ax.set_ylim(0, 1.05)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("bpp score (95% CI)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--run", type=Path, default=DEFAULT_RUN, help="a trained bpp run")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--fnr", type=_floats, default=[0.1, 0.3])
    p.add_argument("--fpr", type=_floats, default=[0.05, 0.2])
    p.add_argument("--latency", type=_floats, default=[0.0, 1.0, 3.0, 6.0])
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--max-steps", type=int, help="control steps per episode (smoke runs)")
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    args = p.parse_args(argv)
    out = args.run / "robustness"
    out.mkdir(parents=True, exist_ok=True)
    todo = [("baseline", 0.0)] + [
        (axis, v) for axis in ("fnr", "fpr", "latency") for v in getattr(args, axis)
    ]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        extra = ["--max-steps", str(args.max_steps)] if args.max_steps else []
        futs = [
            pool.submit(evaluate_point, args.run, a, v, args.episodes, out, extra) for a, v in todo
        ]
        points = [f.result() for f in futs]
    if "error" in points[0]:
        print(f"robustness: the baseline evaluation failed; see {out}/baseline_0.log")
        return 1
    cmd = "python benchmarks/robustness.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = markdown(points, args.run, args.episodes, cmd.strip())
    args.docs.mkdir(parents=True, exist_ok=True)
    (args.docs / "robustness.md").write_text(md)
    (args.docs / "robustness.json").write_text(
        json.dumps(
            {
                "run": str(args.run),
                "episodes": args.episodes,
                "command": cmd.strip(),
                "date": datetime.now(UTC).isoformat(timespec="seconds"),
                "wall_s": round(time.perf_counter() - t0, 1),
                "points": points,
            },
            indent=1,
        )
        + "\n"
    )
    plot(points, args.docs / "robustness.png")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
