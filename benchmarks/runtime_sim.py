"""A MuJoCo task played in real time through the robot runtime (`trainer.evaluation.runtime`).

The sim stands in for the robot: every control period (20 ms at 50 Hz) of wall time it hands
its newest frames and joint positions to `Runtime.step`, which never waits for the
detector, and applies the action the runtime returns. The detector runs in the runtime's
background thread with its real latency:

- `--detector stub`: the sim's ground truth, answering at once and released after the run's
  training latency (as `bpp-eval` does);
- `--detector vlm --vlm openai|gemini|detector --model M [--base-url URL]`: a live backend
  (a distilled detector with `--vlm distilled --model DIR`);
- `--fake-vlm-delay S`: a loopback OpenAI-compatible server (tests/support) that answers
  from the sim's ground truth after S seconds, through the real SDK and HTTP.

    python benchmarks/runtime_sim.py RUN [--episodes 1] [--fake-vlm-delay 3] [--seconds 20]

Prints one row per episode: score, steps, plans, wall time per step (planning steps and the
others, p50 and max, ms), steps that started late (behind real time by over a period),
queries, answers taken in, and each keyframe's query time and when the policy first saw it.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import os
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from data_schemas.tasks import get_task
from trainer.evaluation.online_detectors import DetectorSettings
from trainer.evaluation.runtime import RobotObservation, Runtime, RuntimeOptions

if TYPE_CHECKING:
    from sim.env import SimEnv


def _args(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", type=Path)
    p.add_argument("--episodes", type=int, default=1)
    p.add_argument("--seed", type=int, default=100_000)
    p.add_argument("--seconds", type=float, help="episode length cap, s (default: the task's)")
    p.add_argument("--detector", choices=("stub", "vlm"), default="stub")
    p.add_argument("--vlm", default="openai")
    p.add_argument("--model", default="")
    p.add_argument("--base-url")
    p.add_argument("--latency", type=float, help="detector latency, s (stub: run's Delta)")
    p.add_argument("--fake-vlm-delay", type=float, metavar="S", help="loopback fake VLM")
    p.add_argument("--image-size", type=int, help="render size, px (default: the demos')")
    return p.parse_args(argv)


@contextlib.contextmanager
def _fake_vlm(delay_s: float | None, truth: dict[str, bool]) -> Iterator[str | None]:
    """A fake OpenAI-compatible server answering YES when `truth["yes"]` was set since
    its previous request (the sim's ground truth, latched like the stub's), else NO."""
    if delay_s is None:
        yield None
        return
    from tests.support.vlm_servers import FakeOpenAIServer, ReceivedRequest

    def answer(_: ReceivedRequest) -> str:
        yes, truth["yes"] = truth["yes"], False
        return "YES" if yes else "NO"

    with FakeOpenAIServer(answer=answer, latency_s=delay_s, record_images=False) as srv:
        yield srv.url


def _ms(x: list[float]) -> str:
    if not x:
        return "-"
    return f"{1000 * float(np.median(x)):.1f}/{1000 * max(x):.1f}"


def main(argv: list[str] | None = None) -> int:
    a = _args(argv)
    os.environ.setdefault("MUJOCO_GL", "egl")
    from trainer.evaluation.evaluate import run_env

    truth = {"yes": False}
    with _fake_vlm(a.fake_vlm_delay, truth) as fake_url:
        if fake_url is not None:
            os.environ.setdefault("OPENAI_API_KEY", "fake")
            det = DetectorSettings(name="vlm", vlm="openai", model="fake", base_url=fake_url)
        else:
            det = DetectorSettings(name=a.detector, vlm=a.vlm, model=a.model, base_url=a.base_url)
        if a.latency is not None:
            det = dataclasses.replace(det, latency_s=a.latency)
        # The sim renders raw frames; the demos the run learned from were JPEG at q90.
        opts = RuntimeOptions(jpeg_quality=90)
        with Runtime.load(a.run, detector=det, options=opts) as rt:
            pc = rt.config
            task = get_task(pc.task)
            env = run_env(a.run, pc.task, pc.image_size, a.seed, a.image_size)
            try:
                print(
                    f"run {a.run} ({pc.method}, {task.name}); detector {det.name}"
                    f"{' ' + det.vlm if det.name == 'vlm' else ''}; {env.control_hz} Hz"
                )
                print(
                    "seed | score | steps | plans | plan ms p50/max | step ms p50/max | "
                    "late | queries | answers | keyframes (query s -> seen s)"
                )
                for i in range(a.episodes):
                    _episode(rt, env, a.seed + i, a.seconds, truth, task.signal)
            finally:
                env.close()
    return 0


def _episode(
    rt: Runtime,
    env: SimEnv,
    seed: int,
    seconds: float | None,
    truth: dict[str, bool],
    signal: str | None,
) -> None:
    """One episode paced to the wall clock; prints its row."""
    obs = env.reset(seed=seed)
    rt.reset(obs.task_vector, seed)
    period = 1.0 / env.control_hz
    limit = round(seconds * env.control_hz) if seconds else 1 << 30
    plan_s: list[float] = []
    step_s: list[float] = []
    late = plans = steps = 0
    start = time.monotonic()
    while not env.done and steps < limit:
        t_s = steps * period  # the sim's clock, paced to the wall clock below
        wait = start + t_s - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        elif wait < -period:
            late += 1
        if signal and obs.signals.get(signal):
            truth["yes"] = True
        t0 = time.perf_counter()
        chunk = rt.step(
            RobotObservation(
                images=obs.images,
                proprio=obs.proprio,
                fresh=bool(obs.new_frames) or steps == 0,
                signals=obs.signals,
                oracle=obs.oracle,
            ),
            t_s,
        )
        (plan_s if chunk.fresh else step_s).append(time.perf_counter() - t0)
        plans += chunk.fresh
        obs = env.step(chunk.action)
        steps += 1
    kfs = ", ".join(f"{k.t_ns / 1e9:.1f}->{k.detected_ns / 1e9:.1f}" for k in rt.keyframes)
    print(
        f"{seed} | {env.score:.2f} | {steps} | {plans} | {_ms(plan_s)} | {_ms(step_s)} | "
        f"{late} | {rt.queries} | {rt.queries - rt.pending} | {kfs or '-'}"
    )


if __name__ == "__main__":
    sys.exit(main())
