"""ALOHA episodes (`*.hdf5`, the layout of the ALOHA/ACT recorders), read through h5py.

Layout read (every dataset indexed by control step i = 0..T-1):

- `/observations/images/<cam>`: (T, H, W, 3) uint8 RGB, or (T, L) uint8 JPEG rows padded
  with zeros when the file attribute `compress` is true; `/compress_len` (C, T) gives each
  row's length (cameras in recording order; each row is also checked to end in a JPEG EOI
  marker, and cut at the last one when the lengths do not fit).
- `/observations/qpos` (T, J) and optionally `/observations/qvel`, `/observations/effort`.
- `/action` (T, A); Mobile ALOHA's `/base_action` (T, 2) when present.
- Attributes: `sim`, `compress`, and optionally the control rate in Hz under one of
  `CONTROL_RATE_ATTRS` (50 Hz otherwise).

Topics, so that the episode looks like a bag: `/<cam>` (CompressedImage for JPEG rows, Image
rgb8 for raw arrays; `cam_left_wrist` keeps "wrist" in its name, `cam_high` is the top
camera), `/joint_states` (JointState: position = qpos, velocity = qvel, effort) and `/action`
(JointState, position = action), `/base_action` (Float64MultiArray). Step i is logged at
round(i * 1e9 / rate) ns. Images are read row by row on demand; vectors are read once.
Topics are known by their HDF5 paths too (`StreamNames`): `/observations/qpos` is
`/joint_states`, `/observations/images/cam_high` is `/cam_high`.
"""

from __future__ import annotations

import json
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from data_schemas import messages as M
from data_schemas.episode import EpisodeIndex, StreamNames, TopicInfo
from data_schemas.errors import EpisodeError
from data_schemas.readers.common import LazyHandle, placeholder, translated_errors

DEFAULT_RATE_HZ = 50.0
#: File attributes that may carry the control rate, Hz (first one present wins).
CONTROL_RATE_ATTRS = ("control_rate_hz", "control_freq", "fps", "rate_hz")
JOINT_TOPIC = "/joint_states"
ACTION_TOPIC = "/action"
BASE_ACTION_TOPIC = "/base_action"  # Mobile ALOHA's (T, 2) base velocity commands
METADATA_NAME = "aloha.episode"
_EOI = b"\xff\xd9"
_BLOCK = 64  # image rows read per h5py call in iter_topic


def is_aloha(p: Path) -> bool:
    return p.suffix == ".hdf5" and p.is_file()


def _h5py() -> Any:
    try:
        import h5py
    except ImportError:
        raise EpisodeError(
            "reading ALOHA *.hdf5 episodes needs h5py; install it with `pip install bpp[formats]`"
        ) from None
    return h5py


def _attr(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode(errors="replace")
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class AlohaHdf5Reader:
    """Reader for one ALOHA `*.hdf5` episode."""

    format = "aloha_hdf5"

    def __init__(self, path: Path) -> None:
        self.path = path
        self._file: LazyHandle[Any] = LazyHandle(self._open)
        self._times: np.ndarray = np.zeros(0, np.int64)
        self._cams: dict[str, str] = {}  # topic -> camera dataset name
        self._compressed = False
        self._lengths: dict[str, np.ndarray] = {}  # topic -> (T,) JPEG row lengths

    def _open(self) -> Any:
        try:
            return _h5py().File(self.path, "r")
        except OSError as e:
            if (hint := placeholder(self.path)) is not None:
                raise hint from None
            raise EpisodeError(
                f"{self.path}: not a readable HDF5 file ({str(e)[:120]}); copy it again"
            ) from None

    def close(self) -> None:
        self._file.close()

    # -- index
    def index(self) -> EpisodeIndex:
        with translated_errors(self.path):
            return self._index()

    def _index(self) -> EpisodeIndex:
        f = self._file.get()
        if "observations" not in f or "qpos" not in f["observations"]:
            raise EpisodeError(
                f"{self.path}: no /observations/qpos; not an ALOHA episode "
                "(expected /observations/images/<cam>, /observations/qpos, /action)"
            )
        n = int(f["observations/qpos"].shape[0])
        rate = DEFAULT_RATE_HZ
        for name in CONTROL_RATE_ATTRS:
            if name in f.attrs:
                rate = float(f.attrs[name])
                break
        if not rate > 0:
            raise EpisodeError(f"{self.path}: control rate {rate} Hz is not positive")
        self._times = np.round(np.arange(n, dtype=np.float64) * (1e9 / rate)).astype(np.int64)
        self._compressed = bool(f.attrs.get("compress", False))
        topics: dict[str, TopicInfo] = {
            JOINT_TOPIC: TopicInfo(JOINT_TOPIC, M.JOINT_STATE, self._times.copy())
        }
        if "action" in f:
            if int(f["action"].shape[0]) != n:
                raise EpisodeError(
                    f"{self.path}: /action has {f['action'].shape[0]} rows, qpos {n}; "
                    "the file is truncated, record it again"
                )
            topics[ACTION_TOPIC] = TopicInfo(ACTION_TOPIC, M.JOINT_STATE, self._times.copy())
        if "base_action" in f and int(f["base_action"].shape[0]) == n:
            topics[BASE_ACTION_TOPIC] = TopicInfo(
                BASE_ACTION_TOPIC, M.FLOAT64_ARRAY, self._times.copy()
            )
        images = f["observations"].get("images")
        cam_names = list(images.keys()) if images is not None else []
        for cam in cam_names:
            ds = images[cam]
            if int(ds.shape[0]) != n:
                raise EpisodeError(
                    f"{self.path}: camera {cam} has {ds.shape[0]} frames, qpos {n}; "
                    "the file is truncated, record it again"
                )
            topic = f"/{cam}"
            self._cams[topic] = cam
            jpeg = ds.ndim == 2
            if not jpeg and not (ds.ndim == 4 and ds.shape[3] == 3 and ds.dtype == np.uint8):
                raise EpisodeError(
                    f"{self.path}: camera {cam} has shape {ds.shape} {ds.dtype}; expected "
                    "(T, H, W, 3) uint8 or (T, L) uint8 JPEG rows"
                )
            msgtype = M.COMPRESSED_IMAGE if jpeg else M.IMAGE
            topics[topic] = TopicInfo(topic, msgtype, self._times.copy())
        if self._compressed and "compress_len" in f:
            lens = np.asarray(f["compress_len"][()])
            if lens.ndim == 2 and lens.shape[0] == len(cam_names):
                for i, cam in enumerate(cam_names):
                    self._lengths[f"/{cam}"] = lens[i].astype(np.int64)
        meta = {k: _attr(v) for k, v in f.attrs.items()}
        meta["control_rate_hz"] = repr(rate)
        meta["cameras"] = json.dumps(cam_names)
        end = int(self._times[-1]) if n else 0
        own = {
            JOINT_TOPIC: "/observations/qpos",
            ACTION_TOPIC: "/action",
            BASE_ACTION_TOPIC: "/base_action",
            **{t: f"/observations/images/{cam}" for t, cam in self._cams.items()},
        }
        names = StreamNames("HDF5 dataset", "PATH", own)
        return EpisodeIndex(self.path, self.format, topics, 0, end, {METADATA_NAME: meta}, names)

    # -- fetch
    def fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        with translated_errors(self.path):
            return self._fetch(topic, times_ns)

    def _rows(self, times_ns: Sequence[int]) -> list[tuple[int, int]]:
        """(t_ns, row) for the requested times that are steps, sorted by row."""
        want = np.asarray(sorted(set(int(t) for t in times_ns)), dtype=np.int64)
        idx = np.searchsorted(self._times, want)
        ok = (idx < len(self._times)) & (self._times[np.minimum(idx, len(self._times) - 1)] == want)
        return [(int(t), int(i)) for t, i in zip(want[ok], idx[ok], strict=True)]

    def _fetch(self, topic: str, times_ns: Sequence[int]) -> dict[int, Any]:
        if not times_ns or not len(self._times):
            return {}
        rows = self._rows(times_ns)
        if not rows:
            return {}
        index = [i for _, i in rows]
        if topic in self._cams:
            data = self._file.get()["observations/images"][self._cams[topic]][index]
            return {t: self._image(topic, t, i, data[k]) for k, (t, i) in enumerate(rows)}
        vectors = self._vectors(topic, index)
        if vectors is None:
            return {}
        return {t: vectors(t, k) for k, (t, _) in enumerate(rows)}

    def _image(self, topic: str, t_ns: int, row: int, pixels: np.ndarray) -> Any:
        if pixels.ndim == 3:
            return M.raw_image(t_ns, np.ascontiguousarray(pixels), "rgb8")
        raw = pixels.tobytes()
        lens = self._lengths.get(topic)
        n = int(lens[row]) if lens is not None else 0
        if not (0 < n <= len(raw) and raw[n - 2 : n] == _EOI):
            # Lengths missing or in another camera order: the JPEG ends at its last EOI marker
            # (the padding after it is zeros).
            end = raw.rfind(_EOI)
            if end < 0:
                raise EpisodeError(
                    f"{self.path}: {topic} row {row} is not a JPEG image; the file is corrupt"
                )
            n = end + 2
        return M.compressed_image(t_ns, raw[:n])

    def _vectors(self, topic: str, index: list[int]) -> Any:
        f = self._file.get()
        if topic == ACTION_TOPIC and "action" in f:
            act = np.asarray(f["action"][index], dtype=np.float64)
            return lambda t, k: M.joint_state(t, [], act[k].tolist())
        if topic == BASE_ACTION_TOPIC and "base_action" in f:
            base = np.asarray(f["base_action"][index], dtype=np.float64)
            return lambda t, k: M.float64_array(base[k].tolist())
        if topic != JOINT_TOPIC:
            return None
        obs = f["observations"]
        qpos = np.asarray(obs["qpos"][index], dtype=np.float64)
        qvel = np.asarray(obs["qvel"][index], dtype=np.float64) if "qvel" in obs else None
        eff = np.asarray(obs["effort"][index], dtype=np.float64) if "effort" in obs else None
        return lambda t, k: M.joint_state(
            t,
            [],
            qpos[k].tolist(),
            () if qvel is None else qvel[k].tolist(),
            () if eff is None else eff[k].tolist(),
        )

    def iter_topic(self, topic: str) -> Iterator[tuple[int, Any]]:
        times = [int(t) for t in self._times]
        step = _BLOCK if topic in self._cams else max(1, len(times))
        for s in range(0, len(times), step):
            block = self.fetch(topic, times[s : s + step])
            for t in sorted(block):
                yield t, block[t]
