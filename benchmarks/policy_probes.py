"""What a trained password-task policy reacts to: handover probes on held-out seeds.

    python benchmarks/policy_probes.py runs/vp/oracle runs/vp/bpp --seeds 20

For each run: the scripted expert drives a held-out episode until its k-th press is
released, then the policy takes over (trainer/evaluation/probes.py). The table gives how often the
policy's next press is the password's k-th digit (chance is about 1/3), how often it makes
no press within 5 s, and how far its chunk moves (mean |delta| in action std, same sampler
noise) when the task vector's digits are shifted, the oracle's count is moved on, or the
newest keyframe is dropped. A row for the expert itself (through the same rollout and
policy interface) checks the env, action and timing path: it must succeed every time.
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


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("runs", nargs="+", type=Path, help="bpp-train run folders")
    p.add_argument("--seeds", type=int, default=20, help="held-out episodes per run")
    p.add_argument("--seed", type=int, default=200_000, help="first held-out seed")
    p.add_argument("--execute-steps", type=int, help="default: bpp-eval's default")
    p.add_argument("--json", type=Path, help="also write the rows here")
    args = p.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    from trainer.evaluation.evaluate import probe_setting
    from trainer.evaluation.probes import ExpertPolicy, probe_handover, summarize_handover
    from trainer.evaluation.rollout import DEFAULT_EXECUTE_STEPS, RolloutConfig, run_episode

    execute = args.execute_steps or DEFAULT_EXECUTE_STEPS  # None: whole chunks
    seeds = list(range(args.seed, args.seed + args.seeds))
    rows: list[dict[str, Any]] = []
    for run in args.runs:
        t0 = time.perf_counter()
        pol, task, env, detector = probe_setting(run)
        if not rows:  # the expert through the same path, once
            ok = 0
            for s in seeds:
                expert = ExpertPolicy(env, execute or pol.config.chunk)
                cfg = RolloutConfig(execute_steps=execute)
                ok += run_episode(env, expert, task, s, cfg, None).success
            rows.append(
                {"run": "expert (scripted)", "method": "expert", "success": ok / len(seeds)}
            )
        recs = probe_handover(env, pol, task, seeds, detector, execute)
        rows.append(
            {
                "run": str(run),
                "method": pol.config.method,
                **summarize_handover(recs).to_json(),
                "wall_s": round(time.perf_counter() - t0, 1),
            }
        )
        env.close()
    print(
        "| run | method | next press correct | by press k=0..3 | no press | chunk move "
        "(task / oracle / keyframes, std) |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        if r["method"] == "expert":
            print(f"| {r['run']} | expert | success {r['success']:.2f} | | | |")
            continue
        mv = r["moves"]
        moves = " / ".join(
            f"{mv[k]:.3f}" if k in mv else "-" for k in ("task_vector", "oracle", "keyframes")
        )
        byk = " ".join(f"{v:.2f}" for v in r["by_k"].values())
        print(
            f"| {r['run']} | {r['method']} | {r['next_press_correct']:.2f} (n={r['n']}) | {byk} "
            f"| {r['no_press']:.2f} | {moves} |"
        )
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
