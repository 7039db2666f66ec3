"""The project's JSON records decode field by field (data_schemas/records.py)."""

from __future__ import annotations

import json

import pytest

from data_schemas.records import RecordError
from trainer.config import PRESETS, TrainConfig
from trainer.dataset import Stats
from trainer.distill.artifact import DetectorSpec
from trainer.distill.errors import DistillError

STATS = Stats((0.0, 1.0), (1.0, 2.0), (0.5,), (1.0,), 2, 0, 3, 0, 4.0, 1.0, 50.0, 15.0)


@pytest.mark.parametrize("cfg", list(PRESETS.values()))
def test_configs_and_stats_round_trip_through_json(cfg: TrainConfig) -> None:
    text = json.dumps(cfg.to_json())
    back = TrainConfig.from_json(json.loads(text), "config.json: config")
    assert back == cfg and json.dumps(back.to_json()) == text
    assert Stats.from_json(json.loads(json.dumps(STATS.to_json())), "stats") == STATS


def test_a_wrong_value_names_the_file_and_the_field() -> None:
    bad = {**TrainConfig().to_json(), "lr": "fast"}
    with pytest.raises(RecordError, match=r"^runs/r/checkpoint\.json: config: field 'lr': "):
        TrainConfig.from_json(bad, "runs/r/checkpoint.json: config")
    bad = {**TrainConfig().to_json(), "method": "bp"}
    with pytest.raises(RecordError, match="field 'method': expected one of 'current'"):
        TrainConfig.from_json(bad, "c")
    with pytest.raises(RecordError, match="field 'cameras': expected a list"):
        TrainConfig.from_json({**TrainConfig().to_json(), "cameras": "/cam"}, "c")
    with pytest.raises(RecordError, match="c: expected an object, got NoneType"):
        TrainConfig.from_json(None, "c")


def test_a_missing_field_is_an_error_unless_it_has_a_default() -> None:
    d = STATS.to_json()
    del d["task_dim"]
    with pytest.raises(RecordError, match="stats: missing field 'task_dim'"):
        Stats.from_json(d, "stats")
    assert TrainConfig.from_json({"method": "ptp"}, "c") == TrainConfig(
        method="ptp",
        prediction="epsilon",
        global_cond=False,
        history_window="paper",
        history_pad="mask",
        action_topic="",
        proprio_topic="",
    )  # fields saved runs lacked take their legacy values, the rest the defaults


def test_detector_spec_errors_say_to_redistill() -> None:
    spec = DetectorSpec(
        "t", "a" * 64, ("/c",), ("c",), True, 64, "resnet10", 16, 2.0, weights_sha256="b" * 64
    )
    assert DetectorSpec.from_json(json.loads(json.dumps(spec.to_json())), "d.json") == spec
    with pytest.raises(DistillError, match=r"d\.json: field 'image_size': .*re-run bpp-distill"):
        DetectorSpec.from_json({**spec.to_json(), "image_size": "64"}, "d.json")
