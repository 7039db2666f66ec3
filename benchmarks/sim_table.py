"""The paper's simulation comparison at CPU scale: current, naive, ptp, bpp, oracle per task.

For each task: record expert demos (bpp-sim), label them with the stub VLM (bpp-label),
train the oracle first and evaluate it as a gate (a policy with perfect memory that cannot
do the task says the trainer, not memory, is what limits every method), then train and
evaluate the others closed-loop (bpp-eval with its defaults: the run's own latency, the
measured execution horizon), and write docs/sim_table.md, docs/sim_table.json and a bar
plot docs/sim_table.png. A markdown file keeps what is below its HAND_WRITTEN line.

    python benchmarks/sim_table.py --budget cpu --tasks variable_password

The headline is the success rate with its Wilson 95% interval; the score (the task's
metric) is second. The latency ablation (the paper's reason for the mask) rides along:
`bpp` (its default Delta: 0 s, the stub labeled the demos) is evaluated at detector latency
0 s (matched) and 3 s, and `bpp_d3` (Delta = 3 s, a remote VLM's) at 3 s (matched) and 0 s.
`--runs ...,naive_frozen` adds the paper's frozen-encoder ablation (its appendix Table 3):
naive with the image encoders of the `current` run, frozen (`--init-encoder --freeze-encoder`).
Step cost per method is each run's own clock (metrics.jsonl); runs trained at different
times share the machine with different jobs, so benchmarks/train_step.py (interleaved
steps in one process) is the clean measure of `bpp/current` and `naive/bpp`.

Budgets (demos, model, steps, evaluation episodes; every budget and named run is in
benchmarks/sim_budgets.py):
- tiny: 3 demos, a tiny model, 5 steps, 2 short episodes (a smoke test, ~2 min);
- cpu:  150 demos at 32 px, preset `small` (its steps), the top camera, 50 episodes per
        evaluation;
- defaults: the user's path with no flags: 150 demos at bpp-sim's default 128 px, every
        camera, preset `small` (it trains at 32 px), 50 episodes;
- full: 200 demos at 96 px, preset `medium` (its steps), every camera, 50 episodes;
- shift: Table A of the shifted-history comparison (benchmarks/shift_report.py): 150 demos
        of bpp-sim's default operator mix at 32 px, the top camera, preset `small`; oracle,
        current, naive and bpp (two training seeds each), ptp; every run evaluated on
        `--shift none`, `handover` and `freeze` with 50 episodes each, beside the scripted
        expert with privileged state; seeds pooled; the pre-registered rule's verdict.
        Written to docs/sim_table_shift.{md,json,png}.
- shift_long: Table A at 16,000 steps (the oracle's gate is met there, not at 8,000), naive
        with its validation-chosen 8 s window; docs/sim_table_shift_long.{md,json,png}.

cpu and full record the `original` operator, the script before styles (their tables were
measured on it);
defaults and shift record what bpp-sim records by default (the training mix of styles).

Work files go under --work/BUDGET (default runs/sim_table). A run is reused only when it was
trained with the same arguments, preset values and source code (trainer.core.provenance's
digest of the packages' sources); an evaluation only when its arguments, the policy's step
and the source digest match. Tables print the commit they were made at.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import shutil
import statistics
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))  # shift_report and sim_budgets beside this file
import shift_report  # noqa: E402
from sim_budgets import (  # noqa: E402
    BUDGETS,
    CANDIDATES,
    LABELS,
    RUNS,
    SIM_TASKS,
    STANDARD,
    Budget,
    RunSpec,
)

#: Oracle success below this stops the table: the other methods cannot be judged.
GATE = 0.5


@dataclass
class EvalRow:
    """One (run, evaluation) row of the table."""

    run: str
    method: str
    latency: str
    shift: str = "none"
    episodes: int = 0
    success_rate: float = float("nan")
    success_ci95: list[float] = field(default_factory=list)
    score: float = float("nan")
    score_ci95: list[float] = field(default_factory=list)
    train_s: float = 0.0
    step_ms: float = float("nan")
    eval_s: float = 0.0
    error: str | None = None
    #: The commit the run was trained at when other code than the table's (`--any-code`).
    trained_at: str | None = None


#: The line below which a table's markdown file is the reader's analysis: a rerun rewrites
#: what is above it and keeps the rest, so reproducing a table never erases what was written
#: about it.
HAND_WRITTEN = "<!-- Written by hand below this line; benchmarks/sim_table.py keeps it. -->"


def keep_hand_written(generated: str, old: str | None) -> str:
    """The new file text: `generated`, then the HAND_WRITTEN line and whatever followed it
    in `old` (the file as it was; None when there was none), byte for byte. Without that
    line, on a line of its own, in `old`: `generated` alone."""
    if HAND_WRITTEN in generated:
        raise ValueError("a generated table must not hold the HAND_WRITTEN line")
    if old is None:
        return generated
    m = re.search(rf"^{re.escape(HAND_WRITTEN)}[ \t]*\r?$", old, re.M)
    if m is None:
        return generated
    return generated.rstrip("\n") + "\n\n" + old[m.start() :]


def write_json(path: Path, doc: Any, indent: int | None = None) -> None:
    """`doc` as JSON into `path`, atomically: a table killed mid-write leaves the old file
    (a record, a key or a docs table), never a part of one."""
    from data_schemas.files import atomic_write

    atomic_write(path, (json.dumps(doc, indent=indent) + "\n").encode("utf-8"))


def write_report(path: Path, generated: str) -> Path:
    """Replace the markdown report `path` atomically, keeping its hand-written part
    (keep_hand_written); returns the path written. A report that cannot be read as UTF-8 is
    left as it is and the table goes to `STEM.generated.md` beside it, with a warning."""
    from data_schemas.files import atomic_write

    try:
        old = path.read_bytes().decode("utf-8") if path.is_file() else None
    except (OSError, UnicodeDecodeError) as e:
        beside = path.with_name(f"{path.stem}.generated.md")
        print(f"sim_table: {path}: cannot read it ({e}); the table is in {beside}", flush=True)
        path, old = beside, None
    atomic_write(path, keep_hand_written(generated, old).encode("utf-8"))
    return path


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
    """`b.demos` successful expert demos of `task` (reused when recorded with the same
    arguments and source code)."""
    from trainer.core.provenance import code_version

    demos = work / task / "demos"
    args = ["record", task, str(demos), "-n", str(b.recorded), "--image-size", str(b.image_size)]
    if b.styles is not None:
        args += ["--styles", b.styles]
    if b.appearance:
        args += ["--appearance", b.appearance]
    key = {"args": args[1:2] + args[3:], "code": code_version()["source_sha256"]}
    stamp = work / task / "demos.json"
    have = sorted(demos.glob("*.mcap")) if demos.is_dir() else []
    if len(have) < b.recorded or not same_key(_read_json(stamp), key, b.any_code):
        if demos.exists():
            shutil.rmtree(demos)
        t0 = time.perf_counter()
        _run(_py("sim.cli", *args), work / task / "record.log")
        write_json(stamp, key)
        print(
            f"{task}: recorded {b.recorded} demos in {time.perf_counter() - t0:.0f} s", flush=True
        )
    t0 = time.perf_counter()
    _run(_py("labeler.cli", str(demos), "--task", task), work / task / "label.log")
    print(f"{task}: labeled with the stub in {time.perf_counter() - t0:.1f} s", flush=True)
    return demos


def _training_rows(run: Path) -> list[dict[str, Any]]:
    rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines() if x]
    return [r for r in rows if "loss" in r]


def _trained_step(run: Path) -> int | None:
    try:
        step = json.loads((run / "checkpoint.json").read_text()).get("step")
    except (OSError, ValueError, AttributeError):
        return None
    return step if isinstance(step, int) else None


def _target_steps(spec: RunSpec, b: Budget) -> int:
    if spec.steps is not None:
        return spec.steps
    if b.steps is not None:
        return b.steps
    from trainer.core.config import PRESETS

    return PRESETS[b.preset].steps


#: Beside each finished run: what it was trained with (`trained_with`).
TRAINED_WITH = "sim_table_args.json"


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _record(run: Path) -> Any:
    """The run's `trained_with` key as saved (without the commit, which is not matched)."""
    doc = _read_json(run / TRAINED_WITH)
    if isinstance(doc, dict):
        doc.pop("commit", None)
    return doc


def same_key(saved: Any, key: dict[str, Any], any_code: bool) -> bool:
    """Whether a saved record matches `key`; with `any_code`, whatever code made it."""
    if not any_code or not isinstance(saved, dict):
        return bool(saved == key)
    return {k: v for k, v in saved.items() if k != "code"} == {
        k: v for k, v in key.items() if k != "code"
    }


def trained_commit(run: Path) -> str | None:
    """The commit a run was trained at when that was other source code than today's (None:
    the same code, or no record)."""
    from trainer.core.provenance import code_version

    doc = _read_json(run / TRAINED_WITH)
    if not isinstance(doc, dict) or doc.get("code") == code_version()["source_sha256"]:
        return None
    return str(doc.get("commit") or "unknown")[:12]


def trained_with(spec: RunSpec, b: Budget, work: Path, task: str, steps: int) -> dict[str, Any]:
    """What decides a run's weights, free of where the work folder is: the bpp-train
    arguments, the preset's values (an edited preset is another run), the source code's
    digest and, for a frozen run, the record and step of the run its encoders come from.
    The commit is recorded for the reader, not matched (a docs commit changes no run)."""
    from trainer.core.config import PRESETS
    from trainer.core.provenance import code_version

    args = ["--task", task, "--method", spec.method, "--preset", b.preset, "--steps", str(steps)]
    key: dict[str, Any] = {
        "args": [*args, *spec.flags, *b.train_flags],
        "preset": PRESETS[b.preset].to_json(),
        "code": code_version()["source_sha256"],
    }
    if _n_demos(spec, b) < b.recorded:  # a subset: which demos is part of the run
        key["demos"] = _n_demos(spec, b)
    if spec.frozen_from:
        source = work / task / spec.frozen_from
        key["encoder_from"] = {"record": _record(source), "step": _trained_step(source)}
    return key


def _n_demos(spec: RunSpec, b: Budget) -> int:
    return spec.demos or b.demos


def _demo_files(demos: Path) -> list[Path]:
    """The recorded demos in seed order (the first N are a recording of N)."""
    return sorted(demos.glob("*.mcap"))


def _training_stamp(run: Path) -> Path:
    """Beside a run while it trains: its `trained_with` key, so that a table stopped
    mid-run (a killed job, a machine that went away) resumes it rather than starting over."""
    return run.with_name(run.name + ".training.json")


def _resumable(run: Path, key: dict[str, Any], b: Budget, steps: int) -> bool:
    """Whether `run` is an unfinished training of `key` that `bpp-train --resume` continues
    from its last checkpoint (exactly, trainer.train.loop), short of `steps`."""
    done = _trained_step(run)
    stamp = _read_json(_training_stamp(run))
    if isinstance(stamp, dict):
        stamp.pop("commit", None)
    return (
        not (run / TRAINED_WITH).exists()
        and same_key(stamp, key, b.any_code)
        and done is not None
        and 0 < done < steps
    )


def train(task: str, spec: RunSpec, demos: Path, b: Budget, work: Path) -> Path:
    """Train `spec`, or reuse it when it was trained to the budget's step with the same
    `trained_with`, or resume it when a table stopped while it trained. A run that does not
    match is moved to NAME.replaced, not deleted."""
    run = work / task / spec.name
    steps = _target_steps(spec, b)
    key = trained_with(spec, b, work, task, steps)
    if same_key(_record(run), key, b.any_code) and _trained_step(run) == steps:
        return run
    from trainer.core.provenance import code_version

    commit = code_version()["commit"]
    args = [*key["args"], "--out", str(run), "--threads", str(b.threads)]
    if _resumable(run, key, b, steps):
        print(f"{task}/{spec.name}: resuming at step {_trained_step(run)}", flush=True)
        args.append("--resume")
    elif run.exists():
        aside = run.with_name(run.name + ".replaced")
        shutil.rmtree(aside, ignore_errors=True)
        run.rename(aside)
    if spec.frozen_from:
        args += ["--init-encoder", str(work / task / spec.frozen_from), "--freeze-encoder"]
    n = _n_demos(spec, b)
    paths = [str(demos)] if n >= b.recorded else [str(p) for p in _demo_files(demos)[:n]]
    stamp = _training_stamp(run)
    stamp.parent.mkdir(parents=True, exist_ok=True)
    write_json(stamp, {**key, "commit": commit})
    _run(_py("trainer.cli", *paths, *args), work / task / f"{spec.name}.log")
    write_json(run / TRAINED_WITH, {**key, "commit": commit})
    stamp.unlink()
    return run


def eval_name(shift: str, latency: float | None, eval_seed: int | None) -> str:
    """The stem of a run's evaluation file (and of its `.key.json`) on `shift` at detector
    `latency` (None: the run's own), from test seeds `eval_seed` on (None: bpp-eval's)."""
    tag = "default" if latency is None else f"{latency:g}"
    split = "" if eval_seed is None else f"seed{eval_seed}_"
    return f"eval_{split}latency_{tag}" if shift == "none" else f"eval_{split}{shift}_latency_{tag}"


def evaluate(
    run: Path, spec: RunSpec, latency: float | None, b: Budget, shift: str = "none"
) -> EvalRow:
    """Evaluate `run` at detector `latency` on `shift`; reused only when the saved
    evaluation had the same bpp-eval arguments, policy step and source digest."""
    from trainer.core.provenance import code_version

    name = eval_name(shift, latency, b.eval_seed)
    out = run / f"{name}.json"
    ev = ["--episodes", str(b.episodes), "--videos", "1" if shift == "none" else "0"]
    if b.eval_seed is not None:
        ev += ["--seed", str(b.eval_seed)]
    if shift != "none":  # bpp-eval's default is none: the user's line names no shift
        ev += ["--shift", shift]
    if latency is not None:
        ev += ["--detector-latency", f"{latency:g}"]
    ev += list(b.eval_flags)
    key = {"args": ev, "policy_step": _trained_step(run), "code": code_version()["source_sha256"]}
    doc = _read_json(out) if _read_json(run / f"{name}.key.json") == key else None
    t0 = time.perf_counter()
    if not isinstance(doc, dict):
        cmd = _py("trainer.eval_cli", str(run), *ev, "--out", str(out))
        _run(cmd, run.parent / f"{spec.name}.log")
        doc = json.loads(out.read_text())
        write_json(run / f"{name}.key.json", key)
    det = doc.get("detector") or {}
    row = EvalRow(
        spec.name,
        spec.method,
        f"{det['latency_s']:g} s" if "latency_s" in det else "",
        shift,
        int(doc["episodes"]),
        doc["success_rate"],
        doc["success_ci95"],
        doc["score"],
        doc["score_ci95"],
        eval_s=float(doc.get("wall_s", time.perf_counter() - t0)),
    )
    rows = _training_rows(run)
    if rows:
        row.train_s = float(rows[-1]["time_s"])
        row.step_ms = 1000 * row.train_s / max(1, rows[-1]["step"] + 1)
    return row


def train_and_eval(task: str, spec: RunSpec, demos: Path, b: Budget, work: Path) -> list[EvalRow]:
    """Train one run and evaluate it at each of its latencies; errors become rows."""
    # A shifted table evaluates every run at its own (matched) latency only.
    lats = spec.latencies if b.shifts == ("none",) else (None,)
    try:
        run = train(task, spec, demos, b, work)
        rows = [evaluate(run, spec, lat, b, sh) for sh in b.shifts for lat in lats]
        rows = [replace(r, trained_at=trained_commit(run)) for r in rows]
    except Exception as e:  # one run failing must not lose the others' results
        return [EvalRow(spec.name, spec.method, "", error=str(e))]
    for r in rows:  # one write per line: runs finish on several threads
        sys.stdout.write(
            f"{task:18s} {r.run:8s} shift {r.shift:8s} latency {r.latency or '-':6s} "
            f"success {r.success_rate:.2f} "
            f"[{r.success_ci95[0]:.2f}, {r.success_ci95[1]:.2f}] score {r.score:.3f} "
            f"train {r.train_s:.0f} s ({r.step_ms:.0f} ms/step) eval {r.eval_s:.0f} s\n"
        )
        sys.stdout.flush()
    return rows


def step_ratios(rows: list[EvalRow]) -> dict[str, float]:
    """Per-step training cost ratios from the runs' own clocks: each method's median ms a
    step over its runs (a budget may name them `bpp_long`, `bpp_s1`...); nan where a method
    has no run."""
    by: dict[str, list[float]] = {}
    for r in rows:
        if not r.error and r.step_ms == r.step_ms:  # not nan
            by.setdefault(r.method, []).append(r.step_ms)
    ms = {m: statistics.median(v) for m, v in by.items()}
    nan = float("nan")

    def ratio(a: str, b: str) -> float:
        return ms[a] / ms[b] if a in ms and b in ms and ms[b] > 0 else nan

    return {"bpp/current": ratio("bpp", "current"), "naive/bpp": ratio("naive", "bpp")}


def _ratio_text(x: float) -> str:
    return "n/a" if x != x else f"{x:.2f}x"


def markdown(
    results: dict[str, list[EvalRow]],
    b: Budget,
    cmd: str,
    wall_s: float,
    experts: dict[str, dict[str, shift_report.Cell]] | None = None,
) -> str:
    from trainer.core.provenance import code_version

    code = code_version()
    dirty = " with uncommitted changes" if code["dirty"] else ""
    split = (
        "test seeds from 100000"
        if b.eval_seed is None
        else f"in-distribution validation seeds from {b.eval_seed}"
    )
    lines = [
        "# Simulation comparison at CPU scale",
        "",
        f"Reproduce: `{cmd}` (this invocation: {wall_s / 60:.0f} min wall; runs already "
        "trained and evaluated to these settings are reused). Code: commit "
        f"`{(code['commit'] or 'unknown')[:12]}`{dirty}, sources sha256 "
        f"`{code['source_sha256'][:12]}`.",
        "",
        f"{b.demos} expert demos per task at {b.image_size} px (stub-labeled keyframes), "
        f"preset `{b.preset}`, {b.episodes} evaluation episodes per row ({split}, "
        "never trained on), stub detector. **Success** with its Wilson 95% interval is the "
        "headline; score = the task's metric (bootstrap 95% interval). Latency: the "
        "detector's at evaluation (bpp-eval defaults it to the run's training Delta).",
        "",
    ]
    if b.note:
        lines += [b.note, ""]
    older = sorted(
        {f"{r.run} `{r.trained_at}`" for rs in results.values() for r in rs if r.trained_at}
    )
    if older:
        lines += [
            "Runs trained at other source code (`--any-code`; their arguments and preset "
            f"match, every evaluation ran with this code): {', '.join(older)}.",
            "",
        ]
    if b.shifts != ("none",):
        data = any(s.demos for s in RUNS if s.name in (b.runs or ()))
        for task, rows in results.items():
            if data:
                lines += [f"## Table B, data efficiency: {task}", ""]
                lines += shift_report.markdown_data(table_a(rows), b.demos)
            else:
                lines += [f"## Table A: {task}", "", "Seeds pooled: success [Wilson 95%] · score."]
                gate = (experts or {}).get(task, {})
                lines += ["", *shift_report.markdown(table_a(rows), gate, LABELS, task)]
            lines.append("")
        lines += ["## Every evaluation", ""]
    lines += [
        "| task | run | method | shift | detector latency | success [95% CI] | "
        "score [95% CI] | train s | ms/step | eval s |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, rows in results.items():
        for r in rows:
            label = LABELS.get(r.run, r.run)
            if r.error:
                lines.append(f"| {task} | {label} | {r.method} | | | error: {r.error} | | | | |")
                continue
            lines.append(
                f"| {task} | {label} | {r.method} | {r.shift} | {r.latency} | "
                f"**{r.success_rate:.2f}** "
                f"[{r.success_ci95[0]:.2f}, {r.success_ci95[1]:.2f}] | {r.score:.3f} "
                f"[{r.score_ci95[0]:.2f}, {r.score_ci95[1]:.2f}] | {r.train_s:.0f} | "
                f"{r.step_ms:.0f} | {r.eval_s:.0f} |"
            )
        ratios = step_ratios(rows)
        lines.append("")
        lines.append(
            f"{task}: step cost from the runs' own clocks (other jobs share the machine, so "
            "`benchmarks/train_step.py` is the clean measure; each method's median over its "
            f"runs): bpp/current {_ratio_text(ratios['bpp/current'])}, naive/bpp "
            f"{_ratio_text(ratios['naive/bpp'])} (paper's "
            "training hours: bpp/current 12.84/9.95 = 1.29x, naive/bpp 21.67/12.84 = 1.69x)."
        )
        lines.append("")
    return "\n".join(lines) + "\n"


#: The rule naive_select applies, fixed before any candidate was evaluated.
SELECTION_RULE = (
    "naive's window is the candidate with the highest in-distribution validation success "
    "(ties: the higher score, then the fewer window frames); naive_clock is shown, not eligible"
)


def window_frames(run: Path) -> int:
    """The frames of a trained run's history window (its saved stats' `history_len`)."""
    doc = _read_json(run / "config.json") or {}
    return int(doc.get("stats", {}).get("history_len", 0))


def naive_choice(rows: list[EvalRow], task_dir: Path) -> str | None:
    """The naive_select winner among `rows` by SELECTION_RULE, the runs trained under
    `task_dir` (None: no candidate ran)."""
    ok = [r for r in rows if r.run in CANDIDATES and not r.error]
    if not ok:
        return None
    key = {r.run: (r.success_rate, r.score, -window_frames(task_dir / r.run)) for r in ok}
    return max(ok, key=lambda r: key[r.run]).run


def table_a(rows: list[EvalRow]) -> dict[str, dict[str, shift_report.Cell]]:
    """Rows pooled over training seeds: Table A's cells by row name, then shift. Only
    evaluations at the run's own latency count (a shifted budget has no others)."""
    pool_of = {s.name: s.pool or s.name for s in RUNS}
    by: dict[str, dict[str, list[tuple[float, float, int]]]] = {}
    for r in rows:
        if r.error:
            continue
        cell = by.setdefault(pool_of.get(r.run, r.run), {}).setdefault(r.shift, [])
        cell.append((r.success_rate, r.score, r.episodes))
    return {
        run: {sh: shift_report.pool(ev) for sh, ev in cells.items()} for run, cells in by.items()
    }


def expert_gate(task: str, b: Budget) -> dict[str, shift_report.Cell]:
    """The scripted expert with privileged state on each shift (physics only): the shift
    is recoverable if it succeeds. Same seeds as the evaluations."""
    from data_schemas.tasks import get_task
    from sim.env import make_env
    from trainer.evaluation.evaluate import DEFAULT_SEED
    from trainer.evaluation.probes import expert_config
    from trainer.evaluation.rollout import RolloutConfig, run_episode
    from trainer.evaluation.shifts import ShiftDriver, StateExpert

    env = make_env(task, render=False)
    out = {}
    try:
        for shift in b.shifts:
            res = [
                run_episode(
                    env,
                    StateExpert(env, expert_config(env, 5)),
                    get_task(task),
                    DEFAULT_SEED + i,
                    RolloutConfig(),
                    None,
                    ShiftDriver(shift),  # type: ignore[arg-type]
                )
                for i in range(b.episodes)
            ]
            out[shift] = shift_report.pool(
                [
                    (
                        sum(r.success for r in res) / len(res),
                        sum(r.score for r in res) / len(res),
                        len(res),
                    )
                ]
            )
            print(
                f"{task}: scripted expert, shift {shift}: success {out[shift].rate:.2f}", flush=True
            )
    finally:
        env.close()
    return out


def plot(results: dict[str, list[EvalRow]], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, len(results), figsize=(5.5 * len(results), 3.6), squeeze=False)
    for ax, (task, rows) in zip(axes[0], results.items(), strict=True):
        ok = [r for r in rows if not r.error]
        labels = [
            f"{r.run}\n{r.shift}"
            if r.shift != "none"
            else (f"{r.run}\n@{r.latency}" if r.latency else r.run)
            for r in ok
        ]
        ys = [r.success_rate for r in ok]
        err = np.asarray(
            [[y - r.success_ci95[0], r.success_ci95[1] - y] for y, r in zip(ys, ok, strict=True)]
        ).T
        ax.bar(range(len(ok)), ys, yerr=err if ok else None, capsize=3, color="tab:blue")
        ax.set_xticks(range(len(ok)), labels, fontsize=7)
        ax.set_ylim(0, 1.05)
        ax.set_ylabel("success (Wilson 95% CI)")
        ax.set_title(task, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _code() -> dict[str, Any]:
    from trainer.core.provenance import code_version

    return code_version()


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--budget", choices=sorted(BUDGETS), default="cpu")
    p.add_argument("--tasks", default="variable_password", help="comma-separated sim tasks")
    p.add_argument(
        "--runs",
        help="runs to include (default: the budget's; else " + ", ".join(STANDARD) + ")",
    )
    p.add_argument("--work", type=Path, default=ROOT / "runs" / "sim_table")
    p.add_argument("--docs", type=Path, default=ROOT / "docs", help="where tables/plots go")
    p.add_argument("--jobs", type=int, default=2, help="runs trained/evaluated at once")
    p.add_argument("--steps", type=int, help="override the budget's training steps")
    p.add_argument("--episodes", type=int, help="override the budget's evaluation episodes")
    p.add_argument("--demos", type=int, help="override the budget's demo count (smoke runs)")
    p.add_argument("--no-gate", action="store_true", help="go on when the oracle fails")
    p.add_argument(
        "--threads", type=int, default=1, help="torch threads a training run uses (default 1)"
    )
    p.add_argument(
        "--any-code",
        action="store_true",
        help="reuse demos and runs that other source code made with the same arguments "
        "(evaluations rerun with today's; the table names each run's commit)",
    )
    args = p.parse_args(argv)
    b = BUDGETS[args.budget]
    if args.any_code:
        b = replace(b, any_code=True)
    b = replace(b, threads=max(1, args.threads))
    if args.steps:
        b = Budget(**{**asdict(b), "steps": args.steps})
    if args.episodes:
        b = Budget(**{**asdict(b), "episodes": args.episodes})
    if args.demos:
        b = Budget(**{**asdict(b), "demos": args.demos})
    tasks = [t for t in args.tasks.split(",") if t]
    bad = [t for t in tasks if t not in SIM_TASKS]
    if bad:
        print(f"sim_table: unknown sim task {bad[0]}; known: {', '.join(SIM_TASKS)}")
        return 2
    default_runs = b.runs or STANDARD
    wanted = args.runs.split(",") if args.runs else list(default_runs)
    unknown = [w for w in wanted if w not in {s.name for s in RUNS}]
    if unknown:
        print(f"sim_table: unknown run {unknown[0]}; known: {', '.join(s.name for s in RUNS)}")
        return 2
    by_name = {s.name: s for s in RUNS}
    specs = [by_name[w] for w in wanted]  # in the order given: longest first pays
    shifted = b.shifts != ("none",)
    experts: dict[str, dict[str, shift_report.Cell]] = {}
    t_start = time.perf_counter()
    results: dict[str, list[EvalRow]] = {}
    work = args.work / (b.work_name or args.budget)
    gate_failed = False
    for task in tasks:
        demos = record_demos(task, b, work)
        if shifted:
            experts[task] = expert_gate(task, b)
        rows: list[EvalRow] = []
        # A shifted table trains longest first and gates nothing (its docs read the oracle
        # row beside the verdict); the others gate on the oracle before the rest.
        first = [] if shifted else [s for s in specs if s.name in ("oracle", "current")]
        rest = [s for s in specs if s not in first]
        with ThreadPoolExecutor(max(1, args.jobs)) as pool:
            for part in (first, rest):
                futs = [pool.submit(train_and_eval, task, s, demos, b, work) for s in part]
                rows += [r for f in futs for r in f.result()]
                oracle = next((r for r in rows if r.run == "oracle" and not r.error), None)
                gate = part is first and b.gate and not args.no_gate and oracle is not None
                if gate and oracle is not None and oracle.success_rate < GATE:
                    print(
                        f"{task}: gate failed: oracle success {oracle.success_rate:.2f} < "
                        f"{GATE}; the trainer, not memory, limits every method here "
                        "(pass --no-gate to go on)",
                        flush=True,
                    )
                    gate_failed = True
                    break
        results[task] = rows
    wall = time.perf_counter() - t_start
    cmd = "python benchmarks/sim_table.py " + " ".join(argv if argv is not None else sys.argv[1:])
    args.docs.mkdir(parents=True, exist_ok=True)
    md = markdown(results, b, cmd.strip(), wall, experts)
    if args.budget == "naive_select":
        for task, rows in results.items():
            choice = naive_choice(rows, work / task)
            md += f"\n{task}: chosen **{choice}**. Rule: {SELECTION_RULE}.\n"
    # The main table's budgets share its file; every study has its own.
    main_table = ("tiny", "cpu", "defaults", "full")
    stem = "sim_table" if args.budget in main_table else f"sim_table_{args.budget}"
    doc = {
        "budget": args.budget,
        "settings": asdict(b),
        "command": cmd.strip(),
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "wall_s": round(wall, 1),
        "gate_failed": gate_failed,
        "code": _code(),
        "host": {"python": platform.python_version(), "cpus": os.cpu_count()},
        "tasks": {
            t: {"rows": [asdict(r) for r in rows], "step_ratios": step_ratios(rows)}
            for t, rows in results.items()
        },
    }
    if shifted:
        doc["table_a"] = {
            t: {
                "expert": {k: asdict(v) for k, v in experts.get(t, {}).items()},
                "rows": {
                    run: {k: {**asdict(v), "rate": v.rate, "ci95": v.ci} for k, v in cells.items()}
                    for run, cells in table_a(rows).items()
                },
                "verdict": shift_report.verdict(
                    table_a(rows).get("naive", {}), table_a(rows).get("bpp", {})
                ),
                "rule": shift_report.RULE,
            }
            for t, rows in results.items()
        }
    write_json(args.docs / f"{stem}.json", doc, indent=1)
    plot(results, args.docs / f"{stem}.png")
    write_report(args.docs / f"{stem}.md", md)  # last: the tables are saved whatever it meets
    for task in tasks:
        strip = work / task / "bpp" / "eval_media"
        for png in sorted(strip.glob("filmstrip_*.png"))[:1]:
            shutil.copy(png, args.docs / f"filmstrip_{task}_bpp.png")
    print(md)
    print(f"total wall time {wall:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
