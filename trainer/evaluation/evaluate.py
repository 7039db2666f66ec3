"""Closed-loop evaluation of a run: N episodes in its sim task, summary and eval.json.

`evaluate(run_dir, settings)` loads the run's EMA policy, rolls out episodes with seeds
`seed, seed + 1, ...` (keep them apart from the demo seeds), and writes `RUN_DIR/eval.json`
atomically. The score is the task's metric from the paper's appendix (`env.score`, e.g.
the password tasks' Hamming score); the 95% intervals are Wilson for the success rate and a
seeded percentile bootstrap for the mean score.
"""

from __future__ import annotations

import dataclasses
import json
import platform
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from data_schemas.errors import BppError
from data_schemas.files import atomic_write
from data_schemas.progress import Progress
from data_schemas.tasks import Task, get_task
from sim.record import EpisodeRecorder, episode_path
from trainer.core.provenance import code_version
from trainer.evaluation import eval_choices
from trainer.evaluation.intervals import wilson
from trainer.evaluation.online_detectors import DetectorSettings, make_detector
from trainer.evaluation.rollout import EpisodeResult, RolloutConfig, run_episode
from trainer.evaluation.shifts import HANDOVER_STYLE, ShiftDriver, ShiftName, check_task

if TYPE_CHECKING:
    from sim.env import SimEnv
    from trainer.evaluation.online_detectors import Detector
    from trainer.policy.loaded import LoadedPolicy

SCHEMA = "bpp.eval/1"
#: Seeds of evaluation episodes start here by default (defined apart for bpp-eval --help).
DEFAULT_SEED = eval_choices.DEFAULT_SEED


class EvalError(BppError):
    """The run cannot be evaluated (not a sim task, no checkpoint, ...)."""


@dataclass(frozen=True)
class EvalSettings:
    """The `bpp-eval` flags, resolved."""

    episodes: int = 20
    seed: int = DEFAULT_SEED
    detector: DetectorSettings = field(default_factory=DetectorSettings)
    rollout: RolloutConfig = field(default_factory=RolloutConfig)
    #: Render size, px; None: the size the run's demos were recorded at (else the policy's).
    image_size: int | None = None
    #: Shifted evaluation (`trainer.evaluation.shifts`): none, handover or freeze.
    shift: ShiftName = "none"
    #: Episodes to save as MP4 + filmstrip in RUN_DIR/eval_media/.
    videos: int = 0
    #: Folder to write every rollout into as an episode file (`sim.record`'s format, failed
    #: ones too); None: none written.
    record: Path | None = None
    out: Path | None = None
    device: str = "cpu"


def bootstrap_mean(
    x: np.ndarray, seed: int = 0, n_boot: int = 2000, level: float = 0.95
) -> tuple[float, float]:
    """Percentile bootstrap interval of the mean of `x` `(N,)` (seeded, deterministic)."""
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return (0.0, 0.0)
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, (n_boot, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return (float(lo), float(hi))


def atomic_write_json(path: Path, obj: Any) -> None:
    """Write `obj` as JSON to `path` atomically."""
    atomic_write(path, (json.dumps(obj, indent=1) + "\n").encode())


def recorded_scene(run_dir: Path) -> dict[str, str]:
    """The `bpp.episode` metadata of the first demo listed in the run's config that exists
    (sim demos hold `image_size` and `appearance` there); {} when none can be read."""
    try:
        doc = json.loads((run_dir / "config.json").read_text())
    except (OSError, ValueError):
        return {}
    for p in doc.get("episodes", []) if isinstance(doc, dict) else []:
        path = Path(p if isinstance(p, str) else p.get("path", ""))
        if not path.is_file():
            continue
        try:
            from data_schemas.readers import open_episode

            with open_episode(path) as ep:
                return dict(ep.metadata("bpp.episode"))
        except (BppError, ValueError, OSError):
            return {}
    return {}


def run_env(
    run_dir: Path, task: str, default_size: int, seed: int = 0, image_size: int | None = None
) -> SimEnv:
    """The sim env a run is evaluated in: its demos' scene as recorded (`image_size`, the
    `sim.appearance` options, the time limit of a slower pacing), `image_size` if given,
    else `default_size` for demos that say nothing. Raises EvalError for an appearance this
    version does not know."""
    from sim.appearance import AppearanceError
    from sim.env import make_env

    meta = recorded_scene(run_dir)
    try:
        size = image_size or int(meta.get("image_size") or 0) or default_size
        horizon = float(meta["horizon_s"]) if meta.get("horizon_s") else None
        return make_env(
            task,
            seed=seed,
            image_size=size,
            appearance=meta.get("appearance", ""),
            horizon_s=horizon,
        )
    except (AppearanceError, ValueError) as e:
        raise EvalError(f"{run_dir}: the run's demos were recorded with {e}") from None


def matched_detector(
    det: DetectorSettings, run_latency_s: float, keyframes: bool
) -> DetectorSettings:
    """`det` with its latency defaulted to the run's training Delta (the matched evaluation
    the latency mask was trained for); a run of a `keyframes` method told otherwise gets a
    warning on stderr."""
    if det.latency_s is not None and keyframes and det.latency_s != run_latency_s:
        print(
            f"bpp-eval: warning: detector latency {det.latency_s:g} s differs from the "
            f"{run_latency_s:g} s this run was trained with (--latency); the policy sees "
            "keyframes at other delays than in training",
            file=sys.stderr,
        )
    return det.with_run_latency(run_latency_s)


def probe_setting(run_dir: Path) -> tuple[LoadedPolicy, Task, SimEnv, Detector | None]:
    """What a diagnostic of a run drives (`benchmarks/policy_probes.py`,
    `benchmarks/feature_probe.py`): its EMA policy, its task, the sim env of its demos'
    scene, and the stub detector at its training latency (None for a method without
    keyframes). The caller closes the env and the detector."""
    from trainer.policy.loaded import load_policy

    pol = load_policy(run_dir)
    task = get_task(pol.config.task)
    env = run_env(run_dir, pol.config.task, pol.config.image_size)
    det = matched_detector(DetectorSettings(), pol.train_cfg.delta_s, False)
    detector = make_detector(det, task) if pol.config.needs.keyframes else None
    return pol, task, env, detector


def shift_record(name: ShiftName, results: list[EpisodeResult]) -> dict[str, Any]:
    """What eval.json says of the shift: its name, the held-out style of a handover, and
    how many episodes each scripted choice (presses before the hand-back or the freeze)
    got."""
    counts: dict[str, int] = {}
    for r in results:
        if r.shift is not None:
            key = str(r.shift["press"])
            counts[key] = counts.get(key, 0) + 1
    doc: dict[str, Any] = {"name": name}
    if name == "handover":
        doc |= {"style": HANDOVER_STYLE, "episodes_by_presses": counts}
    elif name == "freeze":
        doc |= {"episodes_by_press": counts, "drift": "odd seeds"}
    return doc


def summarize(results: list[EpisodeResult], seed: int) -> dict[str, Any]:
    """Score, success rate and their 95% intervals over `results`."""
    n = len(results)
    scores = np.asarray([r.score for r in results], np.float64)
    k = sum(r.success for r in results)
    return {
        "score": float(scores.mean()) if n else 0.0,
        "score_ci95": list(bootstrap_mean(scores, seed)),
        "score_ci_method": "percentile bootstrap of the mean, 2000 resamples",
        "success_rate": k / n if n else 0.0,
        "success_ci95": list(wilson(k, n)),
        "success_ci_method": "Wilson score interval",
        "episodes": n,
        #: episodes the task ended itself; the rest ran out of time (`results[].final_oracle`
        #: says where they stopped)
        "task_ended": sum(r.task_ended for r in results),
    }


def evaluate(
    run_dir: Path, settings: EvalSettings, task: Task | None = None
) -> tuple[dict[str, Any], list[EpisodeResult]]:
    """Evaluate the run in `run_dir`; writes eval.json (and media) and returns its content."""
    import torch

    from sim.tasks import TASKS
    from trainer.core.checkpoint import CheckpointError, read_index
    from trainer.policy.loaded import load_policy

    t0 = time.perf_counter()
    run_dir = Path(run_dir)
    try:
        policy = load_policy(run_dir, device=settings.device)
    except (CheckpointError, FileNotFoundError) as e:
        raise EvalError(f"{run_dir}: {e}") from None
    pc = policy.config
    task = task or get_task(pc.task)
    if pc.task not in TASKS:
        raise EvalError(
            f"{run_dir}: task {pc.task!r} has no sim scene (sim tasks: "
            f"{', '.join(sorted(TASKS))}); bpp-eval runs only sim tasks"
        )
    det_settings = matched_detector(settings.detector, policy.train_cfg.delta_s, pc.needs.keyframes)
    settings = dataclasses.replace(settings, detector=det_settings)
    detector = make_detector(det_settings, task) if pc.needs.keyframes else None
    env: SimEnv | None = None
    try:
        env = run_env(run_dir, pc.task, pc.image_size, settings.seed, settings.image_size)
        check_task(settings.shift, env.spec)
        results, media = _rollouts(env, policy, task, settings, detector, run_dir)
        appearance = env.appearance.text()
    finally:
        if env is not None:
            env.close()
        if detector is not None:
            detector.close()
    step = int(read_index(run_dir).get("step", -1))
    doc: dict[str, Any] = {
        "schema": SCHEMA,
        "task": pc.task,
        "method": pc.method,
        "run_dir": str(run_dir),
        "policy_step": step,
        **summarize(results, settings.seed),
        "seed": settings.seed,
        "shift": shift_record(settings.shift, results),
        #: `sim.appearance` options of the scenes, as the run's demos were recorded
        "appearance": appearance,
        "detector": settings.detector.to_json() if pc.needs.keyframes else None,
        "rollout": {
            "execute_steps": settings.rollout.execute_steps or pc.chunk,
            "chunk": pc.chunk,
            "max_steps": settings.rollout.max_steps,
            "jpeg_quality": settings.rollout.jpeg_quality,
            "image_size": env.image_size,
            "control_hz": env.control_hz,
            "query_rate_hz": settings.rollout.query_rate_hz or task.rate_hz,
        },
        "results": [r.to_json() for r in results],
        "media": media,
        "wall_s": round(time.perf_counter() - t0, 2),
        "policy_s": round(sum(r.policy_s for r in results), 2),
        "host": {"python": platform.python_version(), "torch": torch.__version__},
        "code": code_version(),
    }
    atomic_write_json(settings.out or run_dir / "eval.json", doc)
    return doc, results


#: The `style` of a recorded rollout's episode metadata (demos name their operator).
ROLLOUT_STYLE = "policy"


def _recorder(folder: Path | None, env: SimEnv, seed: int) -> EpisodeRecorder | None:
    """A recorder of episode `seed` into `folder` (None: no recording)."""
    if folder is None:
        return None
    folder.mkdir(parents=True, exist_ok=True)
    return EpisodeRecorder(episode_path(folder, env.spec.name, seed))


def _rollouts(
    env: SimEnv,
    policy: LoadedPolicy,
    task: Task,
    settings: EvalSettings,
    detector: Detector | None,
    run_dir: Path,
) -> tuple[list[EpisodeResult], list[str]]:
    """`settings.episodes` rollouts with seeds `settings.seed + i`; the first
    `settings.videos` are saved as media under RUN_DIR/eval_media (paths returned relative
    to `run_dir`)."""
    results: list[EpisodeResult] = []
    media: list[str] = []
    progress = Progress("bpp-eval", settings.episodes, "episode", every=1)
    for i in range(settings.episodes):
        keep = i < settings.videos
        cfg = RolloutConfig(
            execute_steps=settings.rollout.execute_steps,
            max_steps=settings.rollout.max_steps,
            jpeg_quality=settings.rollout.jpeg_quality,
            keep_frames=keep,
            query_rate_hz=settings.rollout.query_rate_hz,
        )
        shift = ShiftDriver(settings.shift) if settings.shift != "none" else None
        seed = settings.seed + i
        rec = _recorder(settings.record, env, seed)
        try:
            res = run_episode(env, policy, task, seed, cfg, detector, shift, rec)
        except BaseException:
            if rec is not None:
                rec.abort()
            raise
        if rec is not None:
            rec.close(env, ROLLOUT_STYLE, policy_method=policy.config.method,
                      policy_run=str(run_dir), shift=settings.shift)  # fmt: skip
        if keep:
            from trainer.evaluation.media import save_episode_media

            media += [
                str(p.relative_to(run_dir))
                for p in save_episode_media(run_dir / "eval_media", res, policy.config.cameras)
            ]
            res.frames.clear()
            res.keyframe_images.clear()
        results.append(res)
        wins = sum(r.success for r in results)
        progress.update(
            1,
            f"seed {res.seed} {'success' if res.success else 'failure'} score {res.score:.2f}"
            f" (so far {wins}/{len(results)} succeeded)",
        )
    progress.close()
    return results, media
