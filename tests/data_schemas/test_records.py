"""The project's JSON records: `encode` writes them, `decode` reads them back field by field
(data_schemas/records.py)."""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from typing import Literal

import pytest

from data_schemas.records import RecordError, decode, encode
from trainer.core.config import PRESETS, TrainConfig
from trainer.data.dataset import Stats
from trainer.distill.artifact import DetectorSpec
from trainer.distill.errors import DistillError

STATS = Stats((0.0, 1.0), (1.0, 2.0), (0.5,), (1.0,), 2, 0, 3, 0, 4.0, 1.0, 50.0, 15.0)


@dataclass(frozen=True)
class Part:
    name: str
    size: float = 1.0


@dataclass(frozen=True)
class Whole:
    kind: Literal["a", "b"]
    parts: tuple[Part, ...]
    tags: tuple[str, ...] = ()
    extra: dict[str, int] = field(default_factory=dict)
    limit: int | None = None


WHOLE = Whole("b", (Part("x", 2), Part("y", 0.5)), ("t1",), {"k": 1})


def test_encode_writes_fields_in_declaration_order_tuples_as_lists_records_as_objects() -> None:
    assert json.dumps(encode(WHOLE)) == (
        '{"kind": "b", "parts": [{"name": "x", "size": 2}, {"name": "y", "size": 0.5}], '
        '"tags": ["t1"], "extra": {"k": 1}, "limit": null}'
    )
    assert encode(Part("x")) == {"name": "x", "size": 1.0}


def test_encode_copies_so_the_record_cannot_be_changed_through_it() -> None:
    d = encode(WHOLE)
    d["extra"]["k"] = 2
    assert WHOLE.extra == {"k": 1}


def test_decode_reads_back_what_encode_wrote() -> None:
    flat = dataclasses.replace(WHOLE, parts=())  # decode has no nested records
    assert decode(Whole, json.loads(json.dumps(encode(flat))), "w.json", "fix") == flat
    assert decode(Part, json.loads(json.dumps(encode(Part("x", 2)))), "p", "fix") == Part("x", 2)


def test_saved_configs_keep_their_key_order() -> None:
    # config.json and checkpoint.json are read back by older and newer versions alike.
    keys = list(TrainConfig().to_json())
    assert keys == [f.name for f in dataclasses.fields(TrainConfig)]
    assert isinstance(TrainConfig(cameras=("/a",)).to_json()["cameras"], list)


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
