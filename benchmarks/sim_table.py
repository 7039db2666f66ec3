"""The paper's simulation comparison at CPU scale: current, naive, ptp, bpp, oracle per task.

For each task: record expert demos (sim.record), label them with the stub VLM (bpp-label),
train every method with one preset (bpp-train), evaluate each closed-loop (bpp-eval, stub
detector), then write docs/sim_table.md, docs/sim_table.json and a grouped bar plot
docs/sim_table.png. Ratios are each method's score over `current` measured in the same run.

    python benchmarks/sim_table.py --budget cpu --tasks variable_password

Budgets (demos, preset, steps, eval episodes):
- tiny: 3 demos at 48 px, a tiny model, 5 steps, 2 short episodes (a smoke test, ~2 min);
- cpu:  60 demos, small preset, 300 steps, 20 episodes (variable_password took ~25 min
        on two cores shared with other work, load 5-10: naive/ptp train steps ~2.3 s,
        current/bpp/oracle ~0.3-0.6 s, an episode 2-7 s, one torch thread each);
- full: 200 demos, small preset, its 2000 steps, 50 episodes.

Work files (demos, runs, logs) go under --work/BUDGET (default runs/sim_table); finished
(train + eval) runs are reused when their eval.json matches the settings; a run trained to
the budget's step but without a matching eval.json is only re-evaluated.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
METHODS = ("current", "naive", "ptp", "bpp", "oracle")
#: Slowest first, so parallel jobs finish together (naive/ptp encode 4 history frames).
ORDER = ("naive", "ptp", "bpp", "current", "oracle")
SIM_TASKS = ("fixed_password", "variable_password", "ingredient_insertion", "drawer_search")
TINY_MODEL = [
    "--image-size", "48", "--chunk", "16", "--encoder-width", "8", "--d-model", "32",
    "--layers", "1", "--heads", "2", "--batch-size", "8", "--warmup-steps", "2",
]  # fmt: skip


@dataclass(frozen=True)
class Budget:
    demos: int
    image_size: int
    steps: int
    episodes: int
    preset: str = "small"
    train_flags: tuple[str, ...] = ()
    eval_flags: tuple[str, ...] = ()


BUDGETS = {
    "tiny": Budget(3, 48, 5, 2, train_flags=tuple(TINY_MODEL), eval_flags=("--max-steps", "100")),
    "cpu": Budget(60, 96, 300, 20),
    "full": Budget(200, 96, 2000, 50),
}


@dataclass
class MethodResult:
    method: str
    run_dir: str
    score: float = float("nan")
    score_ci95: list[float] = field(default_factory=list)
    success_rate: float = float("nan")
    success_ci95: list[float] = field(default_factory=list)
    train_s: float = 0.0
    eval_s: float = 0.0
    final_loss: float | None = None
    error: str | None = None


def _py(module: str, *args: str) -> list[str]:
    return [sys.executable, "-m", module, *args]


def _run(cmd: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"), "OMP_NUM_THREADS": "1"}
    with open(log, "a") as f:
        f.write(f"$ {' '.join(cmd)}\n")
        f.flush()
        rc = subprocess.call(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=ROOT, env=env)
    if rc != 0:
        raise RuntimeError(f"exit {rc}: {' '.join(cmd[2:5])} (see {log})")


def record_demos(task: str, b: Budget, work: Path) -> Path:
    """`b.demos` successful expert demos of `task` (reused when already recorded)."""
    demos = work / task / "demos"
    have = sorted(demos.glob("*.mcap")) if demos.is_dir() else []
    if len(have) < b.demos:
        if demos.exists():
            shutil.rmtree(demos)
        t0 = time.perf_counter()
        args = ["record", task, str(demos), "-n", str(b.demos), "--image-size", str(b.image_size)]
        _run(_py("sim.cli", *args), work / task / "record.log")
        print(f"{task}: recorded {b.demos} demos in {time.perf_counter() - t0:.0f} s", flush=True)
    t0 = time.perf_counter()
    _run(_py("labeler.cli", str(demos), "--task", task), work / task / "label.log")
    print(f"{task}: labeled with the stub in {time.perf_counter() - t0:.1f} s", flush=True)
    return demos


def _reusable(run: Path, b: Budget) -> dict[str, Any] | None:
    try:
        doc = json.loads((run / "eval.json").read_text())
    except (OSError, ValueError):
        return None
    ok = doc.get("policy_step") == b.steps and doc.get("episodes") == b.episodes
    return doc if ok else None


def _trained_step(run: Path) -> int | None:
    try:
        step = json.loads((run / "checkpoint.json").read_text()).get("step")
    except (OSError, ValueError, AttributeError):
        return None
    return step if isinstance(step, int) else None


def train_and_eval(task: str, method: str, demos: Path, b: Budget, work: Path) -> MethodResult:
    run = work / task / method
    res = MethodResult(method, str(run.relative_to(ROOT) if run.is_relative_to(ROOT) else run))
    log = work / task / f"{method}.log"
    try:
        doc = _reusable(run, b)
        if doc is None:
            times_path = run / "bench_times.json"
            if _trained_step(run) == b.steps and times_path.exists():
                res.train_s = json.loads(times_path.read_text())["train_s"]  # re-evaluate only
            else:
                if run.exists():
                    shutil.rmtree(run)
                t0 = time.perf_counter()
                train = ["--task", task, "--method", method, "--out", str(run)]
                train += ["--preset", b.preset, "--steps", str(b.steps), "--threads", "1"]
                _run(_py("trainer.cli", str(demos), *train, *b.train_flags), log)
                res.train_s = time.perf_counter() - t0
                times_path.write_text(json.dumps({"train_s": res.train_s, "eval_s": 0.0}))
            t0 = time.perf_counter()
            ev = [str(run), "--episodes", str(b.episodes), "--threads", "1", "--videos", "1"]
            _run(_py("trainer.eval_cli", *ev, *b.eval_flags), log)
            res.eval_s = time.perf_counter() - t0
            doc = json.loads((run / "eval.json").read_text())
            (run / "bench_times.json").write_text(
                json.dumps({"train_s": res.train_s, "eval_s": res.eval_s})
            )
        else:
            times = json.loads((run / "bench_times.json").read_text())
            res.train_s, res.eval_s = times["train_s"], times["eval_s"]
        res.score, res.score_ci95 = doc["score"], doc["score_ci95"]
        res.success_rate, res.success_ci95 = doc["success_rate"], doc["success_ci95"]
        lines = (run / "metrics.jsonl").read_text().splitlines()
        if lines:  # the trainer's own clock: the same measure for every method
            last = json.loads(lines[-1])
            res.final_loss, res.train_s = last["loss"], float(last["time_s"])
    except Exception as e:  # one method failing must not lose the others' results
        res.error = str(e)
    print(
        f"{task:20s} {method:8s} score {res.score:.3f} success {res.success_rate:.2f} "
        f"train {res.train_s:.0f} s eval {res.eval_s:.0f} s {res.error or ''}",
        flush=True,
    )
    return res


def markdown(results: dict[str, dict[str, MethodResult]], b: Budget, cmd: str) -> str:
    lines = [
        "# Simulation comparison at CPU scale",
        "",
        f"Reproduce: `{cmd}`",
        "",
        f"{b.demos} expert demos per task (stub-labeled keyframes), preset `{b.preset}`, "
        f"{b.steps} training steps, {b.episodes} evaluation episodes per method (seeds from "
        "100000), stub detector without noise or latency for bpp. Score = the task's metric "
        "(`env.score`); 95% intervals: bootstrap (score), Wilson (success). Ratio = score / "
        "`current` score in the same run.",
        "",
        "| task | method | score [95% CI] | ratio vs current | success [95% CI] | "
        "final loss | train s | eval s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for task, row in results.items():
        base = row.get("current")
        for m in METHODS:
            if m not in row:
                continue
            r = row[m]
            if r.error:
                lines.append(f"| {task} | {m} | error: {r.error} | | | | | |")
                continue
            ratio = (
                f"{r.score / base.score:.2f}x"
                if base and not base.error and base.score > 0
                else "n/a"
            )
            loss = f"{r.final_loss:.3f}" if r.final_loss is not None else ""
            lines.append(
                f"| {task} | {m} | {r.score:.3f} [{r.score_ci95[0]:.2f}, {r.score_ci95[1]:.2f}]"
                f" | {ratio} | {r.success_rate:.2f} [{r.success_ci95[0]:.2f}, "
                f"{r.success_ci95[1]:.2f}] | {loss} | {r.train_s:.0f} | {r.eval_s:.0f} |"
            )
    return "\n".join(lines) + "\n"


def plot(results: dict[str, dict[str, MethodResult]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = list(results)
    w = 0.8 / len(METHODS)
    fig, ax = plt.subplots(figsize=(max(5, 2.6 * len(tasks) + 1.5), 3.6))
    for i, m in enumerate(METHODS):
        xs, ys, err = [], [], []
        for j, t in enumerate(tasks):
            r = results[t].get(m)
            if r is None or r.error:
                continue
            xs.append(j + (i - (len(METHODS) - 1) / 2) * w)
            ys.append(r.score)
            err.append([r.score - r.score_ci95[0], r.score_ci95[1] - r.score])
        e = np.asarray(err).T if err else None
        ax.bar(xs, ys, w, yerr=e, capsize=2, label=m)
    ax.set_xticks(range(len(tasks)), tasks)
    ax.set_ylabel("score (95% CI)")
    ax.set_ylim(0, 1.05)
    ax.legend(ncol=5, fontsize=8, loc="upper center", bbox_to_anchor=(0.5, 1.15))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--budget", choices=sorted(BUDGETS), default="cpu")
    p.add_argument("--tasks", default="variable_password", help="comma-separated sim tasks")
    p.add_argument("--methods", default=",".join(METHODS))
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "sim_table")
    p.add_argument("--docs", type=Path, default=ROOT / "docs", help="where tables/plots go")
    p.add_argument("--jobs", type=int, default=2, help="methods trained/evaluated at once")
    p.add_argument("--steps", type=int, help="override the budget's training steps")
    p.add_argument("--episodes", type=int, help="override the budget's evaluation episodes")
    args = p.parse_args(argv)
    b = BUDGETS[args.budget]
    if args.steps:
        b = Budget(**{**asdict(b), "steps": args.steps})
    if args.episodes:
        b = Budget(**{**asdict(b), "episodes": args.episodes})
    tasks = [t for t in args.tasks.split(",") if t]
    methods = [m for m in ORDER if m in args.methods.split(",")]
    bad = [t for t in tasks if t not in SIM_TASKS]
    if bad:
        print(f"sim_table: unknown sim task {bad[0]}; known: {', '.join(SIM_TASKS)}")
        return 2
    t_start = time.perf_counter()
    results: dict[str, dict[str, MethodResult]] = {}
    work = args.work / args.budget
    for task in tasks:
        demos = record_demos(task, b, work)
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            futs = {m: pool.submit(train_and_eval, task, m, demos, b, work) for m in methods}
            results[task] = {m: futs[m].result() for m in METHODS if m in futs}
    cmd = "python benchmarks/sim_table.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.docs.mkdir(parents=True, exist_ok=True)
    md = markdown(results, b, cmd.strip())
    (args.docs / "sim_table.md").write_text(md)
    doc = {
        "budget": args.budget,
        "settings": asdict(b),
        "command": cmd.strip(),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": round(time.perf_counter() - t_start, 1),
        "host": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "tasks": {t: {m: asdict(r) for m, r in row.items()} for t, row in results.items()},
    }
    (args.docs / "sim_table.json").write_text(json.dumps(doc, indent=1) + "\n")
    plot(results, args.docs / "sim_table.png")
    for task in tasks:
        strip = work / task / "bpp" / "eval_media"
        for png in sorted(strip.glob("filmstrip_*.png"))[:1]:
            shutil.copy(png, args.docs / f"filmstrip_{task}_bpp.png")
    print(md)
    print(f"total wall time {time.perf_counter() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
