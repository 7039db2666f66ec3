"""The paper's Fig. 5 analogue: is the press count linearly readable from a policy's features?

    python benchmarks/feature_probe.py RUN... [--fit 20 --eval 10]

For each password-task run (trainer/evaluation/feature_probe.py): a linear probe of the
press count is fit on the policy's pooled features while scripted operators of the training
mix drive held-out episodes, then scored on features from more such episodes (in distribution), from
the policy's own rollouts, and from its rollouts under `--shift handover` and `freeze`.
Each column also gives the majority-class rate of that set (what a probe that ignores the
features reaches). Seeds start at 300000, apart from demos (0, 1, ...) and bpp-eval
(100000, ...).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")
FIRST_SEED = 300_000
SETS = ("expert", "own", "handover", "freeze")


def _majority(y: Any) -> float:
    import numpy as np

    return float(np.bincount(y).max() / len(y)) if len(y) else float("nan")


def probe_run(run: Path, n_fit: int, n_eval: int) -> dict[str, Any]:
    """Fit the probe for `run` and score it on each set (`SETS`)."""
    from sim.styles import TRAINING_MIX, style_for_seed
    from trainer.evaluation.evaluate import probe_setting
    from trainer.evaluation.feature_probe import ProbeSet, Shadow, Tap, fit_probe
    from trainer.evaluation.rollout import RolloutConfig, run_episode
    from trainer.evaluation.shifts import ShiftDriver

    t0 = time.perf_counter()
    pol, task, env, detector = probe_setting(run)
    sets = {name: ProbeSet() for name in ("fit", *SETS)}
    try:
        for i in range(n_fit + n_eval):
            out = sets["fit" if i < n_fit else "expert"]
            drv = Shadow(env, pol, style_for_seed(TRAINING_MIX, i), out)
            run_episode(env, drv, task, FIRST_SEED + i, RolloutConfig(), detector)
        for name in ("own", "handover", "freeze"):
            shift = "none" if name == "own" else name
            for i in range(n_eval):
                seed = FIRST_SEED + n_fit + n_eval + i
                tap = Tap(env, pol, sets[name])
                run_episode(env, tap, task, seed, RolloutConfig(), detector, ShiftDriver(shift))  # type: ignore[arg-type]
    finally:
        env.close()
        if detector is not None:
            detector.close()
    x, y = sets["fit"].arrays()
    n_classes = len(env.task_state.target) + 1  # type: ignore[attr-defined]
    probe = fit_probe(x, y, n_classes)
    row: dict[str, Any] = {"run": str(run), "method": pol.config.method, "fit_n": len(y)}
    row["fit_acc"] = probe.accuracy(x, y)
    for name in SETS:
        xs, ys = sets[name].arrays() if sets[name].labels else (x[:0], y[:0])
        row[name] = {"acc": probe.accuracy(xs, ys), "majority": _majority(ys), "n": len(ys)}
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    return row


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="bpp-train run folders (password tasks)")
    p.add_argument("--fit", type=int, default=20, help="expert-driven episodes to fit on")
    p.add_argument("--eval", type=int, default=10, help="episodes per scored set")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    rows = []
    for run in args.runs:
        rows.append(probe_run(run, args.fit, args.eval))
        print(f"{run}: probed in {rows[-1]['wall_s']:.0f} s", flush=True)
    print("| run | method | fit (n) | " + " | ".join(f"{s} acc (majority)" for s in SETS) + " |")
    print("|---|---|---|" + "---|" * len(SETS))
    for r in rows:
        cells = " | ".join(
            f"{r[s]['acc']:.2f} ({r[s]['majority']:.2f}, n={r[s]['n']})" for s in SETS
        )
        print(f"| {r['run']} | {r['method']} | {r['fit_acc']:.2f} ({r['fit_n']}) | {cells} |")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
