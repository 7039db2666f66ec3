"""Checkpoints: verified loads; tampered, pickled and bogus files are refused."""

from __future__ import annotations

import errno
import hashlib
import json
import os
import pickle
import struct
from pathlib import Path

import pytest
import torch

from trainer.core.checkpoint import (
    CheckpointError,
    NonFiniteError,
    RunWriteError,
    flatten_optimizer,
    load_checkpoint,
    save_checkpoint,
    unflatten_optimizer,
)


def _save(run: Path, step: int = 5, value: float = 1.0) -> None:
    t = {"w": torch.full((3, 2), value), "b": torch.zeros(2)}
    save_checkpoint(
        run, step, t, t, {"state.0.exp_avg": torch.ones(2)}, {"config": {}, "stats": {}}
    )


def _retarget(run: Path, kind: str, data: bytes) -> Path:
    """Replace a tensor file's bytes and update its sha256 in the index (a careful attacker)."""
    idx = json.loads((run / "checkpoint.json").read_text())
    path = run / idx["files"][kind]["name"]
    path.write_bytes(data)
    idx["files"][kind]["sha256"] = hashlib.sha256(data).hexdigest()
    (run / "checkpoint.json").write_text(json.dumps(idx))
    return path


class _Sentinel:
    def __init__(self, path: str) -> None:
        self.path = path

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_roundtrip_and_old_steps_removed(tmp_path):
    _save(tmp_path, 5)
    _save(tmp_path, 10, value=2.0)
    ck = load_checkpoint(tmp_path)
    assert ck.step == 10 and torch.equal(ck.model["w"], torch.full((3, 2), 2.0))
    assert sorted(p.name for p in tmp_path.glob("*.safetensors")) == [
        "ema-00000010.safetensors",
        "model-00000010.safetensors",
        "optimizer-00000010.safetensors",
    ]


def test_tampered_tensor_file_is_refused(tmp_path):
    _save(tmp_path)
    p = tmp_path / "model-00000005.safetensors"
    data = bytearray(p.read_bytes())
    data[-1] ^= 0x01
    p.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="sha256 does not match"):
        load_checkpoint(tmp_path)


def test_pickle_checkpoint_is_refused_and_never_run(tmp_path):
    _save(tmp_path)
    sentinel = tmp_path / "SENTINEL"
    _retarget(tmp_path, "model", pickle.dumps(_Sentinel(str(sentinel))))
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(tmp_path)
    assert not sentinel.exists()
    # A torch.save zip under the expected name is refused the same way.
    buf = tmp_path / "zip.pt"
    torch.save({"x": _Sentinel(str(sentinel))}, buf)
    _retarget(tmp_path, "model", buf.read_bytes())
    with pytest.raises(CheckpointError, match="pickle"):
        load_checkpoint(tmp_path)
    assert not sentinel.exists()


def test_index_naming_a_non_safetensors_file_is_refused(tmp_path):
    _save(tmp_path)
    idx = json.loads((tmp_path / "checkpoint.json").read_text())
    idx["files"]["model"]["name"] = "../model.pt"
    (tmp_path / "checkpoint.json").write_text(json.dumps(idx))
    with pytest.raises(CheckpointError, match="refusing"):
        load_checkpoint(tmp_path)


@pytest.mark.parametrize(
    "header",
    [
        struct.pack("<Q", 2**40) + b"{}",  # header longer than the file
        struct.pack("<Q", 4) + b"[[[[",  # not a JSON object
        struct.pack("<Q", 12) + b'{"a": 1}    ',  # JSON but not a tensor table
        b"\x00\x01",  # too short
    ],
)
def test_bogus_safetensors_header_is_refused(tmp_path, header):
    _save(tmp_path)
    _retarget(tmp_path, "ema", header)
    with pytest.raises(CheckpointError):
        load_checkpoint(tmp_path)


def test_non_finite_tensors_are_never_saved(tmp_path):
    _save(tmp_path, 5)
    bad = {"w": torch.tensor([1.0, float("nan")])}
    with pytest.raises(NonFiniteError):
        save_checkpoint(tmp_path, 6, bad, bad, {}, {})
    assert load_checkpoint(tmp_path).step == 5
    assert not any(".tmp" in p.name for p in tmp_path.iterdir())


def test_missing_checkpoint_names_the_fix(tmp_path):
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path)


def test_optimizer_state_roundtrips_through_tensors():
    p = torch.nn.Parameter(torch.ones(3))
    opt = torch.optim.AdamW([p], lr=0.1)
    p.grad = torch.ones(3)
    opt.step()
    tensors, groups = flatten_optimizer(opt.state_dict())
    json.dumps(groups)
    opt2 = torch.optim.AdamW([torch.nn.Parameter(torch.ones(3))], lr=0.1)
    opt2.load_state_dict(unflatten_optimizer(tensors, groups))
    assert torch.equal(
        opt2.state_dict()["state"][0]["exp_avg"], opt.state_dict()["state"][0]["exp_avg"]
    )


def test_a_save_killed_midway_leaves_the_previous_checkpoint_loadable(tmp_path):
    _save(tmp_path, 5)
    # What a kill between the tensor files and the index leaves behind: new-step files
    # (one complete, one partial) and a temp file, but the old checkpoint.json.
    (tmp_path / "model-00000010.safetensors").write_bytes(
        (tmp_path / "model-00000005.safetensors").read_bytes()
    )
    (tmp_path / "ema-00000010.safetensors").write_bytes(b"\x10\x00")
    (tmp_path / ".optimizer-00000010.safetensors.123.tmp").write_bytes(b"partial")
    ck = load_checkpoint(tmp_path)
    assert ck.step == 5 and torch.equal(ck.model["w"], torch.full((3, 2), 1.0))
    _save(tmp_path, 10, value=3.0)  # the next save replaces the leftovers
    assert load_checkpoint(tmp_path).step == 10
    assert not (tmp_path / "model-00000005.safetensors").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_a_safetensors_header_whose_length_starts_with_0x80_is_not_called_a_pickle(tmp_path):
    """A header of 0x..80 bytes makes a valid file start with the pickle marker byte; such a
    file (an 8000-step cpu-preset run wrote one) must load."""
    from safetensors.torch import save

    for pad in range(0, 2048):
        data = save({"w": torch.ones(2)}, metadata={"pad": "x" * pad})
        if data[:1] == b"\x80":
            break
    else:
        pytest.fail("no padding gave a 0x80 first byte")
    _save(tmp_path)
    _retarget(tmp_path, "model", data)
    ck = load_checkpoint(tmp_path, kinds=("model",))
    assert torch.equal(ck.model["w"], torch.ones(2))


@pytest.mark.parametrize("failing", [1, 2, 4])  # the model file, the ema file, the index
def test_a_save_on_a_full_disk_keeps_the_previous_checkpoint_and_says_so(
    tmp_path, monkeypatch, failing
):
    """ENOSPC at any write of a save: one RunWriteError naming the folder, the intact
    checkpoint and the fix; nothing of the failed save is left to fill the disk further."""
    import trainer.core.checkpoint as ck_mod

    _save(tmp_path, 5)
    before = sorted(p.name for p in tmp_path.iterdir())
    real = ck_mod.atomic_write
    calls = {"n": 0}

    def full_disk(path, data):
        calls["n"] += 1
        if calls["n"] == failing:
            # what a write that runs out of space leaves: a partial temp file (removed by
            # atomic_write itself) and the error
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(path))
        real(path, data)

    monkeypatch.setattr(ck_mod, "atomic_write", full_disk)
    with pytest.raises(RunWriteError) as e:
        _save(tmp_path, 10, value=2.0)
    msg = str(e.value)
    assert msg.startswith(f"{tmp_path}: disk full while writing the checkpoint at step 10")
    assert "the checkpoint at step 5 is intact" in msg and "--resume" in msg
    assert "\n" not in msg
    assert sorted(p.name for p in tmp_path.iterdir()) == before
    ck = load_checkpoint(tmp_path)
    assert ck.step == 5 and torch.equal(ck.model["w"], torch.full((3, 2), 1.0))


@pytest.mark.parametrize("umask", [0o022, 0o002, 0o077])
def test_tensor_files_get_the_mode_the_umask_allows(tmp_path, umask):
    old = os.umask(umask)
    try:
        _save(tmp_path, 5)
    finally:
        os.umask(old)
    modes = {p.name: p.stat().st_mode & 0o777 for p in tmp_path.iterdir()}
    assert set(modes.values()) == {0o666 & ~umask}, modes
