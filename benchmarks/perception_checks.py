"""What each sim task's policy sees and how long it has to decide, recorded beside the tables.

1. **Decision slack** (physics only, no rendering): over expert episodes of each of the
   paper's three tasks in each operator style, the time from each keyframe (a rising edge
   of the task's signal) to the first decision that depends on it: the hand leaving the
   keyframe's place (the commanded x-y more than `LEAVE_M` from where it was at the
   keyframe) or the next keyframe (a repeated press), whichever comes first. A detector
   whose answers arrive later than this cannot help that decision whatever the method, so
   it bounds the useful latency.
2. **Camera strips**: every camera at the training resolution (`--size`, 32 px by default),
   at four moments of one expert episode (start, first keyframe, a later keyframe, end),
   magnified with nearest-neighbour pixels so a reader sees exactly the policy's pixels;
   the password tasks also with the `sim.appearance` options. Written to
   `docs/perception_<task>[_<options>].png`.

Prints a table and writes `docs/perception.md` / `.json`.

    python benchmarks/perception_checks.py [--episodes 12] [--size 32] [--docs docs]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import sim
from sim.appearance import APPLIES
from sim.env import recording_horizon_s
from sim.styles import ABLATION, HELD_OUT, LEGACY, TRAINING_MIX

#: Distance the commanded hand must move from the keyframe's place to count as leaving, m.
LEAVE_M = 0.02
#: The paper's three tasks. In drawer_search the hand keeps pulling the drawer after the
#: keyframe (the drawer opening), so leaving its place is not a decision there.
SLACK_TASKS = ("fixed_password", "variable_password", "ingredient_insertion")
#: Magnification of the strips' pixels.
ZOOM = 4


def slacks(task: str, style: str, seeds: range) -> list[float]:
    """Decision slack, s, of every keyframe in expert episodes `seeds` of `task`."""
    # The recording's horizon: a slower pacing (dwell) needs longer to finish.
    env = sim.make_env(task, render=False, horizon_s=recording_horizon_s(task, [style]))
    signal = env.spec.signal
    out: list[float] = []
    for seed in seeds:
        obs = env.reset(seed=seed)
        policy = env.expert(style)
        was, open_kf = False, None  # open_kf: (t of the keyframe, its commanded x-y)
        while not env.done:
            action = policy(obs)
            obs = env.step(action)
            t = obs.t_ns / 1e9
            now = bool(obs.signals[signal])
            if open_kf is not None:
                gone = np.linalg.norm(action[:2] - open_kf[1]) > LEAVE_M
                if gone or (now and not was):
                    out.append(t - open_kf[0])
                    open_kf = None
            if now and not was:
                open_kf = (t, np.asarray(action[:2], float))
            was = now
    env.close()
    return out


def strip(task: str, size: int, appearance: str, seed: int = 0) -> np.ndarray:
    """(rows = cameras, cols = 4 moments) of `size` px frames, magnified `ZOOM` times."""
    env = sim.make_env(task, seed=seed, image_size=size, appearance=appearance)
    obs = env.reset(seed=seed)
    policy = env.expert("steady")
    signal, was = env.spec.signal, False
    shots = [obs.images]
    edges: list[dict[str, np.ndarray]] = []
    while not env.done:
        obs = env.step(policy(obs))
        now = bool(obs.signals[signal])
        if now and not was:
            edges.append(obs.images)
        was = now
    env.close()
    edges = edges or [obs.images]  # an episode without a keyframe shows its end twice
    shots += [edges[0], edges[max(1, len(edges) // 2)] if len(edges) > 1 else edges[0]]
    shots.append(obs.images)
    rows = [np.concatenate([s[topic] for s in shots], 1) for topic in sorted(obs.images)]
    grid = np.concatenate(rows, 0)
    return cv2.resize(
        grid, (grid.shape[1] * ZOOM, grid.shape[0] * ZOOM), interpolation=cv2.INTER_NEAREST
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--episodes", type=int, default=12, help="expert episodes per style")
    p.add_argument("--size", type=int, default=32, help="the training resolution, px")
    p.add_argument("--docs", type=Path, default=Path(__file__).resolve().parents[1] / "docs")
    args = p.parse_args()
    t0 = time.perf_counter()
    rows: list[dict[str, Any]] = []
    for task in SLACK_TASKS:
        for style in (*TRAINING_MIX, *HELD_OUT, *LEGACY, *ABLATION):
            s = np.asarray(slacks(task, style, range(args.episodes)))
            rows.append(
                {
                    "task": task,
                    "style": style,
                    "keyframes": int(s.size),
                    "median_s": round(float(np.median(s)), 2),
                    "p10_s": round(float(np.percentile(s, 10)), 2),
                    "min_s": round(float(s.min()), 2),
                }
            )
            r = rows[-1]
            print(
                f"{task:22s} {style:11s} {r['keyframes']:5d} keyframes  slack median "
                f"{r['median_s']:.2f} s, 10th pct {r['p10_s']:.2f} s, min {r['min_s']:.2f} s",
                flush=True,
            )
    strips = []
    for task in sim.list_tasks():
        options = [""] + (["colour_caps,keypad_camera"] if task in APPLIES["colour_caps"] else [])
        for app in options:
            name = f"perception_{task}{'_' + app.replace(',', '_') if app else ''}.png"
            img = strip(task, args.size, app)
            cv2.imwrite(str(args.docs / name), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            strips.append({"task": task, "appearance": app, "png": name})
    doc = {"size_px": args.size, "leave_m": LEAVE_M, "slack": rows, "strips": strips}
    (args.docs / "perception.json").write_text(json.dumps(doc, indent=1) + "\n")
    (args.docs / "perception.md").write_text(markdown(doc, args.episodes))
    print(f"wrote {args.docs / 'perception.md'} in {time.perf_counter() - t0:.0f} s")


def markdown(doc: dict[str, Any], episodes: int) -> str:
    lines = [
        "# Perception checks: what the policy sees, and how long it has to decide",
        "",
        "Written by `python benchmarks/perception_checks.py` (physics and rendering only).",
        "",
        f"**Decision slack**: over {episodes} expert episodes per task (the paper's three; in",
        "drawer_search the hand keeps pulling the drawer after its keyframe, so leaving is",
        "no decision there) and operator style, the",
        "time from each keyframe to the first decision that depends on it (the commanded hand",
        f"leaving the keyframe's place by more than {doc['leave_m'] * 100:.0f} cm, or the next",
        "keyframe). A keyframe detected later than this cannot inform that decision, whatever",
        "the method: it bounds the latency a policy can be trained for on these demos.",
        "",
        "| task | style | keyframes | median, s | 10th percentile, s | min, s |",
        "|---|---|---|---|---|---|",
    ]
    for r in doc["slack"]:
        lines.append(
            f"| {r['task']} | {r['style']} | {r['keyframes']} | {r['median_s']:.2f} | "
            f"{r['p10_s']:.2f} | {r['min_s']:.2f} |"
        )
    lines += [
        "",
        f"**Camera strips** at {doc['size_px']} px, the training resolution (one row per",
        "camera, sorted by topic; columns: start, first keyframe, a later keyframe, end;",
        f"pixels magnified {ZOOM}x, nothing smoothed):",
        "",
    ]
    for s in doc["strips"]:
        what = f" with `{s['appearance']}`" if s["appearance"] else ""
        lines += [f"- {s['task']}{what}: ![{s['task']}]({s['png']})"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    main()
