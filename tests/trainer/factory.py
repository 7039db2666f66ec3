"""Synthetic episodes shaped like sim recordings, written with the real writers (for the
trainer tests and benchmarks/train_step.py).

Cameras /cam_top and /cam_wrist (JPEG, 15 Hz), /joint_states and /action (JointState,
50 Hz), /bpp/ground_truth (JSON, 50 Hz), metadata `bpp.episode` with a task vector, and a
keyframe sidecar written with `data_schemas.sidecar.save`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from data_schemas import messages as m
from data_schemas.hashing import episode_sha256
from data_schemas.images import encode_jpeg
from data_schemas.sidecar import (
    EpisodeRef,
    Keyframe,
    LabelerInfo,
    Query,
    Sidecar,
    TaskRef,
    save,
    sidecar_path,
)
from data_schemas.tasks import get_task
from data_schemas.writer import McapEpisodeWriter

NS = 1_000_000_000
CAMS = ("/cam_top/image/compressed", "/cam_wrist/image/compressed")
JOINTS = ("j0", "j1", "j2")


def write_episode(
    path: Path,
    seed: int = 0,
    duration_s: float = 3.0,
    cam_hz: float = 15.0,
    ctrl_hz: float = 50.0,
    px: int = 40,
    keyframes_s: tuple[float, ...] = (0.6, 1.6),
    task: str = "fixed_password",
    nan_action_at: int | None = None,
    ground_truth: bool = True,
) -> Path:
    """A small episode; actions are smooth functions of time whose phase depends on `seed`
    and the keyframe count (so history carries information). Returns `path`."""
    rng = np.random.default_rng(seed)
    phase = float(rng.uniform(0, 2 * math.pi))
    kf_ns = [round(k * NS) for k in keyframes_s]
    n_ctrl = round(duration_s * ctrl_hz)
    with McapEpisodeWriter(path) as w:
        for i in range(round(duration_s * cam_hz)):
            t = round(i * NS / cam_hz)
            for ci, cam in enumerate(CAMS):
                img = np.zeros((px, px, 3), np.uint8)
                img[..., ci] = int(127 + 120 * math.sin(phase + t / NS))
                x = int((px - 8) * (0.5 + 0.5 * math.sin(t / NS + ci)))
                img[4:12, x : x + 8] = 255
                w.write(cam, m.COMPRESSED_IMAGE, t, m.compressed_image(t, encode_jpeg(img, 90)))
        for i in range(n_ctrl):
            t = round(i * NS / ctrl_hz)
            passed = sum(k <= t for k in kf_ns)
            q = [math.sin(phase + t / NS + j) + 0.3 * passed for j in range(len(JOINTS))]
            w.write("/joint_states", m.JOINT_STATE, t, m.joint_state(t, JOINTS, q))
            a = [v + 0.05 for v in q]
            if nan_action_at is not None and i == nan_action_at:
                a[0] = float("nan")
            w.write("/action", m.JOINT_STATE, t, m.joint_state(t, JOINTS, a))
            if ground_truth:
                onehot = [0.0] * 3
                onehot[min(passed, 2)] = 1.0
                gt = {
                    "signals": {"button_pressed": any(0 <= t - k < NS // 4 for k in kf_ns)},
                    "oracle": onehot,
                }
                w.write("/bpp/ground_truth", m.STRING, t, m.string(json.dumps(gt)))
        w.write_metadata(
            "bpp.episode",
            {
                "task": task,
                "seed": str(seed),
                "success": "true",
                "score": "1.0",
                "task_vector": json.dumps([1.0, 0.0]),
                "image_size": str(px),
                "sim": "true",
            },
        )
    return path


def write_sidecar(
    episode: Path, task_name: str, keyframes_s: tuple[float, ...], source: str = "vlm"
) -> Path:
    task = get_task(task_name)
    sha = episode_sha256(episode)
    from data_schemas.readers import open_episode

    with open_episode(episode) as ep:
        start, end = ep.start_ns, ep.end_ns
        steps = [ep.step_at(round(k * NS)) for k in keyframes_s]
    kfs = {round(k * NS) for k in keyframes_s}
    queries = tuple(
        Query(t_ns=t, answer="yes" if t in kfs else "no", raw="x", latency_ms=1.0)
        for t in sorted({*range(start, end + 1, NS // 5), *kfs})
    )
    sc = Sidecar(
        episode=EpisodeRef(path=episode.name, sha256=sha, start_ns=start, end_ns=end),
        task=TaskRef(name=task.name, prompt_sha256=task.prompt_sha256),
        detector=LabelerInfo(backend="stub", model="ground-truth", rate_hz=5.0, cameras=(CAMS[1],)),
        queries=queries,
        keyframes=tuple(
            Keyframe(t_ns=round(k * NS), step=s, source=source)  # type: ignore[arg-type]
            for k, s in zip(keyframes_s, steps, strict=True)
        ),
        complete=True,
    )
    p = sidecar_path(episode, task.name)
    save(p, sc, None)
    return p


def make_dataset_dir(root: Path, n: int = 3, task: str = "fixed_password", **kw: object) -> Path:
    """`n` labeled episodes under `root/eps` (keyframe times vary per episode)."""
    d = root / "eps"
    d.mkdir(parents=True, exist_ok=True)
    for i in range(n):
        kfs = ((0.6, 1.6), (1.0,), (0.4, 1.2, 2.0))[i % 3]
        ep = write_episode(d / f"ep_{i}.mcap", seed=i, keyframes_s=kfs, task=task, **kw)  # type: ignore[arg-type]
        write_sidecar(ep, task, kfs)
    return d


#: Tiny model flags for CLI runs in tests.
TINY = [
    "--image-size",
    "32",
    "--chunk",
    "8",
    "--backbone",
    "resnet10",
    "--encoder-width",
    "8",
    "--d-model",
    "32",
    "--layers",
    "1",
    "--heads",
    "2",
    "--batch-size",
    "8",
    "--warmup-steps",
    "2",
    "--lr",
    "1e-3",
    "--latency",
    "0.5",
    "--log-every",
    "1",
]
