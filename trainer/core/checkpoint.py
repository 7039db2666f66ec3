"""Checkpoints: safetensors for tensors, one JSON file for everything else.

A checkpoint at step N is `model-N.safetensors`, `ema-N.safetensors`,
`optimizer-N.safetensors` (AdamW state flattened to `state.<param>.<name>` tensors) and
`checkpoint.json`, which names those files with their sha256, and holds the config, the
normalization stats, the step, the optimizer's param groups, the EMA update count, the
RNG states (base64) and the data-order description. Every file is written atomically
(temp + fsync + `os.replace`) and `checkpoint.json` last, so a run killed mid-save still
has a complete, verifiable previous checkpoint; files of older steps are removed only
after the new `checkpoint.json` is in place. A save that fails (disk full, a read-only
folder) removes what it wrote and raises `RunWriteError`, whose message names the folder,
the checkpoint that is still intact and the fix. Files get mode 0666 less the umask, like
every other file of the run.

Loading verifies each tensor file's sha256 and refuses anything that is not a
safetensors file (pickles, torch.save zips, bogus headers) with `CheckpointError`. Nothing
here ever unpickles.
"""

from __future__ import annotations

import base64
import contextlib
import errno
import hashlib
import json
import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as safetensors_bytes

from data_schemas.errors import BppError
from data_schemas.files import atomic_write, read_json

FORMAT = "bpp.checkpoint/1"
INDEX = "checkpoint.json"
KINDS = ("model", "ema", "optimizer")
_NAME = re.compile(r"^(model|ema|optimizer)-\d{8}\.safetensors$")
#: Temp files a killed save leaves behind; the next save removes them.
_TMP = re.compile(
    r"^\.((model|ema|optimizer)-\d{8}\.safetensors|checkpoint\.json|config\.json|metrics\.jsonl)"
    r"\.\w+\.tmp$"
)
_MAX_HEADER = 100 << 20


class CheckpointError(BppError):
    """A checkpoint is missing, damaged, tampered with or not a safetensors file."""


class NonFiniteError(BppError):
    """A loss, gradient, batch or weight is NaN or infinite."""


class RunWriteError(BppError):
    """The run folder could not be written (disk full, quota, read-only, permissions)."""


def write_failure(run_dir: Path, what: str, e: OSError) -> RunWriteError:
    """One line for `e`, raised while writing `what` into `run_dir`: the cause, the
    checkpoint that is still intact, and the fix."""
    if e.errno in (errno.ENOSPC, errno.EDQUOT):
        cause = "disk full"
    else:
        cause = (e.strerror or str(e)).lower()
    try:
        step = read_index(run_dir).get("step")
    except CheckpointError:
        step = None
    if isinstance(step, int):
        kept, then = f"the checkpoint at step {step} is intact", "continue with --resume"
    else:
        kept, then = "no checkpoint was saved", "train again"
    return RunWriteError(
        f"{run_dir}: {cause} while writing {what}; {kept}. Free space there (or fix the "
        f"folder) and {then}"
    )


@dataclass(frozen=True)
class Loaded:
    """A verified checkpoint: tensors by kind and the JSON index."""

    step: int
    meta: dict[str, Any]
    model: dict[str, torch.Tensor]
    ema: dict[str, torch.Tensor]
    optimizer: dict[str, torch.Tensor]


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(1 << 20):
            h.update(block)
    return h.hexdigest()


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_bytes(path: Path, data: bytes) -> None:
    """Write `data` to `path` atomically (data_schemas.files.atomic_write)."""
    atomic_write(path, data)


def _save_tensors(path: Path, tensors: dict[str, torch.Tensor]) -> str:
    """Write `tensors` to `path` atomically (mode 0666 less the umask); their sha256."""
    data = safetensors_bytes({k: v.detach().contiguous().cpu() for k, v in tensors.items()})
    atomic_write(path, data)
    return hashlib.sha256(data).hexdigest()


def flatten_optimizer(sd: dict[str, Any]) -> tuple[dict[str, torch.Tensor], list[dict[str, Any]]]:
    """AdamW `state_dict()` -> (tensors `state.<pid>.<name>`, JSON-able param groups)."""
    tensors: dict[str, torch.Tensor] = {}
    for pid, st in sd["state"].items():
        for name, v in st.items():
            t = v if isinstance(v, torch.Tensor) else torch.tensor(float(v))
            tensors[f"state.{pid}.{name}"] = t
    groups = [
        {k: list(v) if isinstance(v, tuple) else v for k, v in g.items()}
        for g in sd["param_groups"]
    ]
    return tensors, groups


def unflatten_optimizer(
    tensors: dict[str, torch.Tensor], groups: list[dict[str, Any]]
) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for key, v in tensors.items():
        _, pid, name = key.split(".", 2)
        state.setdefault(int(pid), {})[name] = v
    pg = [{k: tuple(v) if k == "betas" else v for k, v in g.items()} for g in groups]
    return {"state": state, "param_groups": pg}


def rng_state() -> dict[str, Any]:
    out: dict[str, Any] = {
        "torch": base64.b64encode(torch.get_rng_state().numpy().tobytes()).decode()
    }
    if torch.cuda.is_available():
        out["cuda"] = [
            base64.b64encode(s.numpy().tobytes()).decode() for s in torch.cuda.get_rng_state_all()
        ]
    return out


def set_rng_state(d: dict[str, Any]) -> None:
    raw = base64.b64decode(d["torch"])
    torch.set_rng_state(torch.frombuffer(bytearray(raw), dtype=torch.uint8))
    if "cuda" in d and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(
            [torch.frombuffer(bytearray(base64.b64decode(s)), dtype=torch.uint8) for s in d["cuda"]]
        )


def _all_finite(tensors: dict[str, torch.Tensor]) -> str | None:
    for k, v in tensors.items():
        if v.dtype.is_floating_point and not bool(torch.isfinite(v).all()):
            return k
    return None


def save_checkpoint(
    run_dir: Path,
    step: int,
    model: dict[str, torch.Tensor],
    ema: dict[str, torch.Tensor],
    optimizer: dict[str, torch.Tensor],
    meta: dict[str, Any],
) -> None:
    """Write the checkpoint for `step`; refuses (NonFiniteError) to save non-finite tensors."""
    kinds = {"model": model, "ema": ema, "optimizer": optimizer}
    for kind, tensors in kinds.items():
        bad = _all_finite(tensors)
        if bad is not None:
            raise NonFiniteError(
                f"{run_dir}: {kind} tensor {bad} is not finite at step {step}; "
                "not saving. Lower --lr or check the data"
            )
    files: dict[str, dict[str, str]] = {}
    try:
        for kind, tensors in kinds.items():
            name = f"{kind}-{step:08d}.safetensors"
            files[kind] = {"name": name, "sha256": _save_tensors(run_dir / name, tensors)}
        _fsync_dir(run_dir)
        index = {"format": FORMAT, "step": step, "files": files, **meta}
        atomic_bytes(run_dir / INDEX, json.dumps(index, indent=1, allow_nan=False).encode())
    except OSError as e:
        _remove_unlisted(run_dir, [f["name"] for f in files.values()])
        raise write_failure(run_dir, f"the checkpoint at step {step}", e) from None
    keep = {f["name"] for f in files.values()}
    for p in run_dir.iterdir():
        if (_NAME.match(p.name) and p.name not in keep) or _TMP.match(p.name):
            with contextlib.suppress(FileNotFoundError):
                p.unlink()


def _remove_unlisted(run_dir: Path, names: list[str]) -> None:
    """Remove the files `names` of a failed save that the index on disk does not list
    (they only take space, and a full disk needs it)."""
    try:
        listed = {f.get("name") for f in read_index(run_dir).get("files", {}).values()}
    except (CheckpointError, AttributeError):
        listed = set()
    for name in names:
        if name not in listed:
            with contextlib.suppress(OSError):
                (run_dir / name).unlink()


def read_index(run_dir: Path) -> dict[str, Any]:
    path = run_dir / INDEX
    meta = read_json(
        path,
        CheckpointError,
        missing=f"{path}: no checkpoint; train first (bpp-train ... --out {run_dir})",
        unreadable=lambda e: (
            f"{path}: unreadable checkpoint index ({e}); delete the run folder or restore it"
        ),
    )
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise CheckpointError(f"{path}: not a {FORMAT} index; was it written by bpp-train?")
    return meta


def _check_safetensors(path: Path) -> None:
    """Refuse anything but a plausible safetensors file before the parser sees it."""
    with open(path, "rb") as f:
        head = f.read(9)
    size = path.stat().st_size
    # A safetensors file starts with its header length (8 bytes, little-endian) and then
    # '{'. Its first byte can be 0x80 (a header of 0x..80 bytes), so that byte alone does
    # not mean pickle: only a file that is not a plausible safetensors file is called one.
    plausible = len(head) == 9 and head[8:9] == b"{"
    if not plausible and (head[:1] == b"\x80" or head[:2] == b"PK"):
        raise CheckpointError(
            f"{path}: is a pickle/torch.save file, not safetensors; refusing "
            "to load it (pickles can run code). Re-train or convert it"
        )
    if len(head) < 9:
        raise CheckpointError(
            f"{path}: too short for a safetensors file; the checkpoint is damaged"
        )
    (n,) = struct.unpack("<Q", head[:8])
    if n > _MAX_HEADER or n + 8 > size or head[8:9] != b"{":
        raise CheckpointError(
            f"{path}: bogus safetensors header; the checkpoint is damaged or was tampered with"
        )


def load_tensors(path: Path, sha256: str | None) -> dict[str, torch.Tensor]:
    """Verified tensors of one safetensors file (sha256 checked when given)."""
    if not path.is_file():
        raise CheckpointError(f"{path}: missing; the checkpoint is incomplete")
    if sha256 is not None and _sha256(path) != sha256:
        raise CheckpointError(
            f"{path}: sha256 does not match {INDEX}; the file was changed "
            "after saving (tampered or damaged). Restore it or re-train"
        )
    _check_safetensors(path)
    try:
        return load_file(str(path))
    except (SafetensorError, ValueError, OSError) as e:
        raise CheckpointError(f"{path}: not a valid safetensors file ({e})") from None


def load_checkpoint(run_dir: Path, kinds: tuple[str, ...] = KINDS) -> Loaded:
    """Read and verify the latest checkpoint in `run_dir` (only the `kinds` asked for)."""
    meta = read_index(run_dir)
    files = meta.get("files")
    if not isinstance(files, dict):
        raise CheckpointError(f"{run_dir / INDEX}: has no 'files' table")
    out: dict[str, dict[str, torch.Tensor]] = {k: {} for k in KINDS}
    for kind in kinds:
        entry = files.get(kind)
        if not isinstance(entry, dict) or not isinstance(entry.get("name"), str):
            raise CheckpointError(f"{run_dir / INDEX}: no {kind} file listed")
        name = entry["name"]
        if not _NAME.match(name):
            raise CheckpointError(
                f"{run_dir / INDEX}: {kind} file {name!r} is not a "
                "<kind>-<step>.safetensors name; refusing to load it"
            )
        out[kind] = load_tensors(run_dir / name, str(entry.get("sha256", "")))
    step = meta.get("step")
    if not isinstance(step, int) or step < 0:
        raise CheckpointError(f"{run_dir / INDEX}: bad step {step!r}")
    return Loaded(
        step=step, meta=meta, model=out["model"], ema=out["ema"], optimizer=out["optimizer"]
    )
