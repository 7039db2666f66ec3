"""Tiny real review episodes (MCAP with two cameras and an action stream) and labeled
sidecars, for the viewer tests, the reliability rows on the viewer and the review benchmarks."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from data_schemas.hashing import episode_sha256
from data_schemas.images import encode_jpeg
from data_schemas.messages import COMPRESSED_IMAGE, JOINT_STATE, compressed_image, joint_state
from data_schemas.sidecar import (
    Answer,
    EpisodeRef,
    Keyframe,
    LabelerInfo,
    Query,
    Review,
    Sidecar,
    TaskRef,
    save,
    sidecar_path,
)
from data_schemas.writer import McapEpisodeWriter

TASK = "drawer_search"
CAMERAS = ("/cam_top/image/compressed", "/cam_wrist/image/compressed")
SEC = 1_000_000_000


#: What a browser sends first; viser counts a client as connected once it arrives.
CAMERA_MESSAGE = {
    "type": "ViewerCameraMessage",
    "wxyz": (1.0, 0.0, 0.0, 0.0),
    "position": (3.0, 3.0, 3.0),
    "fov": 1.0,
    "near": 0.01,
    "far": 100.0,
    "image_height": 480,
    "image_width": 640,
    "look_at": (0.0, 0.0, 0.0),
    "up_direction": (0.0, 0.0, 1.0),
}


def frame_jpeg(cam: int, i: int, size: tuple[int, int] = (160, 120)) -> bytes:
    """A recognisable frame: a colour gradient, a moving square and the frame number."""
    w, h = size
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = np.linspace(40, 200, w, dtype=np.uint8)[None, :]
    img[..., 1] = np.linspace(200, 60, h, dtype=np.uint8)[:, None]
    img[..., 2] = 90 + 80 * cam
    x = (i * 7) % (w - 30)
    cv2.rectangle(img, (x, h // 3), (x + 28, h // 3 + 28), (255, 255, 255), -1)
    cv2.putText(img, f"c{cam} #{i}", (6, h - 10), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1)
    return encode_jpeg(img, 85)


def write_episode(
    path: Path,
    seconds: float = 5.0,
    cam_hz: float = 10.0,
    cameras: tuple[str, ...] = CAMERAS,
    size: tuple[int, int] = (160, 120),
    action_hz: float = 50.0,
    distinct_frames: int | None = None,
) -> Path:
    """An MCAP episode starting at t=1 s: cameras at `cam_hz`, /action at `action_hz`.

    With `distinct_frames`, each camera cycles through that many drawn frames (a long
    episode is then quick to write)."""
    start = SEC
    drawn: dict[tuple[int, int], bytes] = {}
    with McapEpisodeWriter(path) as w:
        n = int(seconds * cam_hz)
        for i in range(n + 1):
            t = start + round(i * SEC / cam_hz)
            j = i if distinct_frames is None else i % distinct_frames
            for c, topic in enumerate(cameras):
                if (c, j) not in drawn:
                    drawn[(c, j)] = frame_jpeg(c, j, size)
                w.write(topic, COMPRESSED_IMAGE, t, compressed_image(t, drawn[(c, j)]))
                if distinct_frames is None:
                    drawn.clear()
        for i in range(int(seconds * action_hz) + 1):
            t = start + round(i * SEC / action_hz)
            w.write("/action", JOINT_STATE, t, joint_state(t, ["j0"], [i / 100.0]))
        w.write_metadata("bpp.episode", {"task": TASK, "sim": "true"})
    return path


def make_sidecar(
    start_ns: int,
    end_ns: int,
    answers: str = "nnyynnnyyn",
    cameras: tuple[str, ...] = (CAMERAS[1],),
    sha256: str = "0" * 64,
) -> Sidecar:
    """A labeled, unreviewed sidecar with 1 Hz queries and vlm keyframes at rising edges."""
    queries = []
    for k, a in enumerate(answers):
        t = start_ns + k * SEC
        if t > end_ns:
            break
        names: dict[str, Answer] = {"y": "yes", "n": "no", "u": "unknown"}
        ans = names[a]
        queries.append(
            Query(t_ns=t, answer=ans, raw=ans.upper(), latency_ms=100.0 + k, cached=k % 2 == 1)
        )
    kfs = []
    prev = "no"
    for q in queries:
        if q.answer == "yes" and prev == "no":
            kfs.append(Keyframe(t_ns=q.t_ns, step=(q.t_ns - start_ns) * 50 // SEC, source="vlm"))
        if q.answer != "unknown":
            prev = q.answer
    return Sidecar(
        episode=EpisodeRef(path="ep.mcap", sha256=sha256, start_ns=start_ns, end_ns=end_ns),
        task=TaskRef(name=TASK, prompt_sha256="1" * 64),
        detector=LabelerInfo(backend="stub", model="stub", rate_hz=1.0, cameras=cameras),
        queries=tuple(queries),
        keyframes=tuple(kfs),
        complete=True,
        review=Review(),
    )


def write_labeled(
    folder: Path,
    name: str = "ep_a.mcap",
    seconds: float = 5.0,
    answers: str = "nnyynn",
    size: tuple[int, int] = (160, 120),
) -> tuple[Path, Path]:
    """An episode and its sidecar beside it; returns (episode, sidecar)."""
    ep = write_episode(folder / name, seconds, size=size)
    start, end = SEC, SEC + int(seconds * SEC)
    sc_path = sidecar_path(ep, TASK)
    sc = make_sidecar(start, end, answers, sha256=episode_sha256(ep))
    save(sc_path, sc, None)
    return ep, sc_path
