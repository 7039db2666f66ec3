"""bpp with a distilled keyframe detector in the loop, beside bpp on oracle keyframes.

Table A's bpp rows use the stub, which answers from the simulator's ground truth: those
keyframes are exact. Here every keyframe comes from a model that sees only pixels:

1. `bpp-distill` a detector from the training demos' stub labels (the teacher), at the
   demos' resolution;
2. `bpp-label` the same demos with it (`--vlm distilled`) into a sidecar folder of its own;
3. `bpp-train` bpp on those labels, with Table A's settings;
4. `bpp-eval` it with the same detector online (`--detector vlm --vlm distilled --model`),
   on the Table A shifts, seeds and episode count.

With `--rollouts N` the detector also learns from the policy's own behaviour: before step 1,
the first oracle-keyframe bpp run is rolled out on N in-distribution episodes (seeds from
ROLLOUT_SEED, apart from the demos', test and validation seeds; no shift) with `bpp-eval
--record`, the stub labels those rollouts, and the detector is distilled from demos and
rollouts together (DAgger's idea for the detector: the states a policy reaches that no
demo shows, such as an empty hand over the bowl, with the teacher's answers). The policy
is still trained on the demos alone.

`--seeds K` trains bpp on the detector's labels with K seeds (0 to K-1: seed 0 with the
oracle-keyframe run's arguments as they are, seed i adding `--seed i`) and pools them, as the
oracle-keyframe row pools its runs.

Each step is skipped when its output exists (delete the folder to redo it); a training
that stopped short is resumed, and an evaluation of bpp on the detector's labels made at
an earlier step of its run is redone (the rollouts come from the finished oracle-keyframe
run and are kept). The training
demos are the first `--demos` of a sim_table work folder (`benchmarks/sim_table.py
--budget shift` for Table A); the oracle-keyframe row is read from that folder's bpp runs
(pooled seeds), and bpp here is trained with the first of those runs' own bpp-train
arguments (task, preset, steps, cameras), so the two rows differ only in their keyframes.
Shifts default to Table A's on the tasks that take them (the password and ingredient
tasks) and to `none` elsewhere. Writes `docs/STEM.{md,json}` (`--stem`, default `detector_in_loop`).

    python benchmarks/detector_in_loop.py --work runs/sim_table/shift [--demos 150]
    python benchmarks/detector_in_loop.py --work runs/sim_table/shift \
        --oracle-runs bpp_long,bpp_long_s1 --stem detector_in_loop_long  # 16,000 steps
    python benchmarks/detector_in_loop.py --work runs/sim_table/gate_plain \
        --task ingredient_insertion_easy --oracle-runs bpp_long,bpp_long_s1 \
        --stem detector_in_loop_ingredient_easy
    python benchmarks/detector_in_loop.py --work runs/sim_table/gate_plain \
        --task ingredient_insertion_easy --oracle-runs bpp_long,bpp_long_s1 \
        --rollouts 100 --seeds 2 --stem detector_in_loop_ingredient_easy_r100
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from data_schemas.files import atomic_write

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
from shift_report import SHIFTS, pool  # noqa: E402
from sim_table import (  # noqa: E402
    TRAINED_WITH,
    _py,
    _read_json,
    _record,
    _run,
    _trained_step,
    eval_name,
    write_json,
)

#: The default task: Table A's.
SHIFT_TASK = "variable_password"
#: First seed of the rollouts the detector learns from (`--rollouts`): apart from the demo
#: seeds (from 0), the test seeds (100,000), the offline probes' (200,000) and the
#: validation seeds (300,000).
ROLLOUT_SEED = 400_000


def _step(name: str, done: bool, cmd: list[str], log: Path) -> None:
    if done:
        print(f"{name}: reused", flush=True)
        return
    t0 = time.perf_counter()
    _run(cmd, log)
    print(f"{name}: {time.perf_counter() - t0:.0f} s", flush=True)


def _pooled(runs: list[Path], name: str) -> dict[str, Any] | None:
    """Success pooled over the runs' `name` evaluations (None when one is missing)."""
    docs = [json.loads((r / name).read_text()) for r in runs if (r / name).is_file()]
    if len(docs) != len(runs) or not docs:
        return None
    c = pool([(d["success_rate"], d["score"], d["episodes"]) for d in docs])
    return {"success": c.rate, "ci95": list(c.ci), "n": c.episodes, "seeds": c.seeds}


def training_state(run: Path, steps: int) -> str:
    """Where training `run` to `steps` steps stands: "done" when it has finished, "resume"
    when it stopped short (the trainer checkpoints as it goes, so a killed run has a
    checkpoint; `bpp-train --resume` continues it), "new" when it has none."""
    step = _trained_step(run)
    if step is None:
        return "new"
    return "done" if step >= steps else "resume"


def evaluated(path: Path, step: int | None) -> bool:
    """Whether `path` is an evaluation of the policy at training step `step` (an evaluation
    of a run that has since trained on is stale)."""
    doc = _read_json(path)
    return isinstance(doc, dict) and step is not None and doc.get("policy_step") == step


def oracle_train_args(run: Path) -> list[str]:
    """The bpp-train arguments (task, method, preset, steps and the budget's flags) that
    sim_table trained `run` with, from its record; SystemExit when it has none."""
    doc = _record(run)
    if not isinstance(doc, dict):
        raise SystemExit(
            f"{run / TRAINED_WITH}: missing; train the run with benchmarks/sim_table.py first"
        )
    args: list[str] = doc["args"]
    return args


def flag(args: list[str], name: str) -> str | None:
    """The value of `name` in an argument list (None when absent)."""
    return args[args.index(name) + 1] if name in args[:-1] else None


def takes_shifts(task: str) -> bool:
    """Whether bpp-eval --shift applies to sim task `task` (its episodes are steps)."""
    from sim.tasks import TASKS
    from trainer.evaluation.shifts import ShiftError, check_task

    try:
        check_task("handover", TASKS[task])
    except ShiftError:
        return False
    return True


def _demo_size(stamp: Path) -> str:
    """The demos' recorded resolution, px, from sim_table's record stamp (`demos.json`)."""
    if not stamp.is_file():
        raise SystemExit(f"{stamp}: missing; record the demos with benchmarks/sim_table.py")
    return flag(json.loads(stamp.read_text())["args"], "--image-size") or "32"


def loop_folder(steps: int, rollouts: int) -> str:
    """The study's folder name: its own per training length and rollout count, so a longer
    study or one taught on rollouts never reuses another's detector or run."""
    name = "detector_loop" if steps == 8000 else f"detector_loop_{steps}"
    return f"{name}_r{rollouts}" if rollouts else name


def seed_run(i: int) -> str:
    """The folder of bpp's training seed `i` on the detector's labels."""
    return "bpp_detector" if i == 0 else f"bpp_detector_s{i}"


def train_command(
    demos: list[str], train_args: list[str], seed: int, sidecars: Path, run: Path, threads: int
) -> list[str]:
    """bpp-train on the detector's labels (`sidecars`) with the oracle-keyframe run's
    arguments; training seed `seed` (0: that run's own, none added) into `run`."""
    extra = ["--seed", str(seed)] if seed else []
    return _py("trainer.cli", *demos, *train_args, *extra, "--sidecars", str(sidecars),
               "--out", str(run), "--threads", str(threads))  # fmt: skip


def _rollouts(policy_run: Path, out: Path, task: str, n: int, log: Path) -> Path:
    """`n` stub-labeled in-distribution rollouts of `policy_run` (oracle keyframes), recorded
    into `out/rollouts`; returns that folder."""
    folder = out / "rollouts"
    ev = ["--episodes", str(n), "--seed", str(ROLLOUT_SEED), "--videos", "0"]
    _step("rollouts", (out / "rollouts.json").is_file(),
          _py("trainer.eval_cli", str(policy_run), *ev, "--record", str(folder),
              "--out", str(out / "rollouts.json")), log)  # fmt: skip
    _step("label rollouts", len(list(folder.glob("*.keyframes.json"))) >= n,
          _py("labeler.cli", str(folder), "--task", task), log)  # fmt: skip
    return folder


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--work", type=Path, required=True, help="a sim_table work folder (BUDGET)")
    p.add_argument("--task", default=SHIFT_TASK, help=f"task (default {SHIFT_TASK})")
    p.add_argument("--demos", type=int, default=150, help="training demos (Table A: 150)")
    p.add_argument("--episodes", type=int, default=50)
    p.add_argument("--distill-steps", type=int, default=400, help="bpp-distill's default")
    p.add_argument(
        "--shifts",
        help=f"comma-separated (default: {','.join(SHIFTS)} where the task takes them, else none)",
    )
    p.add_argument(
        "--oracle-runs",
        default="bpp,bpp_s1",
        help="the work folder's bpp runs (oracle keyframes) to pool beside it, comma-separated",
    )
    p.add_argument(
        "--rollouts",
        type=int,
        default=0,
        help="rollouts of the oracle-keyframe run the detector learns from too (default 0)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        help="bpp training seeds on the detector's labels, pooled (default 1)",
    )
    p.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch threads of bpp's training (default 1, for a machine shared with other "
        "jobs; 2 on an idle 2-core machine trains about 1.4 times as fast)",
    )
    p.add_argument("--docs", type=Path, default=ROOT / "docs")
    p.add_argument("--stem", default="detector_in_loop", help="the docs files' name")
    a = p.parse_args()
    task = a.task
    base = a.work / task
    oracle_runs = a.oracle_runs.split(",")
    train_args = oracle_train_args(base / oracle_runs[0])
    steps = int(flag(train_args, "--steps") or 8000)
    shifts = (a.shifts or (",".join(SHIFTS) if takes_shifts(task) else "none")).split(",")
    demos = sorted((base / "demos").glob("*.mcap"))[: a.demos]
    if len(demos) < a.demos:
        raise SystemExit(f"{base / 'demos'}: {len(demos)} demos, {a.demos} wanted")
    # Its own folder per training length, so a longer study never reuses a shorter run.
    out = base / loop_folder(steps, a.rollouts)
    out.mkdir(exist_ok=True)
    log = out / "log.txt"
    det, side = out / "detector", out / "sidecars"
    paths = [str(d) for d in demos]
    size = _demo_size(a.work / task / "demos.json")
    t0 = time.perf_counter()
    taught = paths
    if a.rollouts:
        taught = [*paths, str(_rollouts(base / oracle_runs[0], out, task, a.rollouts, log))]
    _step(
        "distill",
        (det / "detector.json").is_file(),
        _py("trainer.distill_cli", *taught, "--task", task, "--out", str(det),
            "--image-size", size, "--steps", str(a.distill_steps), "--threads", "1"),
        log,
    )  # fmt: skip
    _step(
        "label",
        side.is_dir() and len(list(side.rglob("*.json"))) >= len(demos),
        _py("labeler.cli", *paths, "--task", task, "--vlm", "distilled", "--model", str(det),
            "--out", str(side)),
        log,
    )  # fmt: skip
    runs = [out / seed_run(i) for i in range(a.seeds)]
    for i, run in enumerate(runs):
        cmd = train_command(paths, train_args, i, side, run, a.threads)
        state = training_state(run, steps)
        _step(
            f"train {run.name}",
            state == "done",
            [*cmd, "--resume"] if state == "resume" else cmd,
            log,
        )
    rows: list[dict[str, Any]] = []
    for shift in shifts:
        name = "eval.json" if shift == "none" else f"eval_{shift}.json"
        ev = ["--episodes", str(a.episodes), "--videos", "0", "--shift", shift]
        ev += ["--detector", "vlm", "--vlm", "distilled", "--model", str(det)]
        for run in runs:
            cmd = _py("trainer.eval_cli", str(run), *ev, "--out", str(run / name))
            _step(f"eval {run.name} {shift}", evaluated(run / name, _trained_step(run)), cmd, log)
        # The oracle-keyframe runs' evaluations, by the names sim_table gives them.
        oracle_kf = _pooled([base / r for r in oracle_runs], f"{eval_name(shift, None, None)}.json")
        mine = _pooled(runs, name)
        rows.append({"shift": shift, "detector": mine, "oracle_keyframes": oracle_kf})
    doc = {"task": task, "demos": a.demos, "steps": steps, "train_args": train_args,
           "rows": rows, "rollouts": a.rollouts, "seeds": a.seeds,
           "wall_s": round(time.perf_counter() - t0)}  # fmt: skip
    write_json(a.docs / f"{a.stem}.json", doc, indent=1)
    lines = [
        f"| shift | bpp, distilled detector in the loop ({a.seeds} seeds pooled) | bpp, "
        f"oracle keyframes (stub, {len(oracle_runs)} seeds pooled) | difference |",
        "|---|---|---|---|",
    ]
    for r in rows:
        d, o = r["detector"], r["oracle_keyframes"]
        cell = lambda x: f"{x['success']:.2f} [{x['ci95'][0]:.2f}, {x['ci95'][1]:.2f}]"  # noqa: E731
        diff = f"{d['success'] - o['success']:+.2f}" if d and o else "-"
        lines.append(
            f"| {r['shift']} | {cell(d) if d else '-'} | {cell(o) if o else '-'} | {diff} |"
        )
    atomic_write(a.docs / f"{a.stem}.md", ("\n".join(lines) + "\n").encode("utf-8"))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
