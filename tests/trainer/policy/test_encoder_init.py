"""--init-encoder / --freeze-encoder: encoders copied from another run and kept fixed."""

from __future__ import annotations

import json

import pytest
import torch

from tests.trainer.factory import TINY
from trainer.cli import main as train_main
from trainer.core.checkpoint import load_checkpoint


def _train(data, out, method, *extra):
    args = [str(data), "--task", "fixed_password", "--method", method, "--out", str(out)]
    return train_main([*args, "--steps", "6", "--ckpt-every", "6", *TINY, *extra])


@pytest.fixture(scope="module")
def current_run(dataset_dir, tmp_path_factory):
    run = tmp_path_factory.mktemp("enc") / "current"
    assert _train(dataset_dir, run, "current") == 0
    return run


def _encoders(tensors):
    return {k: v for k, v in tensors.items() if k.startswith("encoders.")}


def test_frozen_encoders_are_the_source_runs_and_stay_fixed(dataset_dir, current_run, tmp_path):
    out = tmp_path / "naive_frozen"
    assert (
        _train(dataset_dir, out, "naive", "--init-encoder", str(current_run), "--freeze-encoder")
        == 0
    )
    src = _encoders(load_checkpoint(current_run, kinds=("ema",)).ema)
    ck = load_checkpoint(out)
    assert src and set(_encoders(ck.model)) == set(src)
    for kind in (ck.model, ck.ema):  # six updates later: bit-identical to the source's EMA
        assert all(torch.equal(kind[k], v) for k, v in src.items())
    # Everything else trained: the decoder moved away from its initialisation.
    assert any(
        not k.startswith("encoders.") and not torch.equal(ck.model[k], ck.ema[k]) for k in ck.model
    )
    cfg = json.loads((out / "config.json").read_text())["config"]
    assert cfg["freeze_encoder"] is True and cfg["encoder_init"] == str(current_run.resolve())


def test_initialised_but_trainable_encoders_start_from_the_source(
    dataset_dir, current_run, tmp_path
):
    out = tmp_path / "naive_init"
    assert _train(dataset_dir, out, "naive", "--init-encoder", str(current_run)) == 0
    src = _encoders(load_checkpoint(current_run, kinds=("ema",)).ema)
    model = load_checkpoint(out).model
    assert any(not torch.equal(model[k], v) for k, v in src.items())  # they trained


def test_a_mismatched_source_run_is_refused_with_the_fix(
    dataset_dir, current_run, tmp_path, capsys
):
    out = tmp_path / "bad"
    rc = _train(dataset_dir, out, "naive", "--init-encoder", str(current_run), "--image-size", "48")
    assert rc == 1
    err = capsys.readouterr().err
    assert str(current_run) in err and "image_size is 32" in err and "--image-size 32" in err
    rc = _train(dataset_dir, tmp_path / "bad2", "naive", "--init-encoder", str(tmp_path / "nope"))
    assert rc == 1 and "nope" in capsys.readouterr().err
