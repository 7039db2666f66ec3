"""Reliability rows 1, 2 and 8: truncated and bit-flipped episodes, fuzzed sidecars.

The sweeps here sample offsets (the first and last 256 bytes plus random ones);
`scripts/reliability_report.py` runs them at every offset and writes docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import json
import math
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas import sidecar as sc
from data_schemas.errors import SidecarError
from tests.data_schemas.test_sidecar import make_sidecar
from tests.episode_factory import FORMATS
from tests.reliability.conftest import DENSE
from tests.reliability.sweeps import bitflip_sweep, truncation_sweep

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("fmt", FORMATS)
def test_row1_every_truncation_gives_one_line_error_and_no_sidecar(
    tmp_path: Path, fmt, record_figure
) -> None:
    res = truncation_sweep(tmp_path, fmt, dense=DENSE, sample=60)
    record_figure(
        1,
        f"truncation, {fmt}",
        f"{res.clean:,}/{res.total:,} clean one-line errors; {res.sidecars} sidecars, "
        f"{res.tracebacks} tracebacks, {res.labeled} labeled from a prefix"
        + (
            " (cut at the first/last 1 KiB and 1,500 random offsets)"
            if DENSE
            else " (cut at the first/last 256 B and 60 random offsets)"
        ),
        res.ok,
    )
    assert res.total >= 300
    assert res.sidecars == 0 and res.labeled == 0 and res.tracebacks == 0, res.failures
    assert res.clean == res.total, res.failures


@pytest.mark.parametrize("fmt", FORMATS)
def test_row2_bit_flips_are_never_up_to_date_and_never_crash(
    tmp_path: Path, fmt, record_figure
) -> None:
    flips = 400 if DENSE else 40
    res = bitflip_sweep(tmp_path, fmt, flips=flips, seed=sum(map(ord, fmt)))
    record_figure(
        2,
        f"bit flips, {fmt}",
        f"{res.clean}/{res.total} never reported up to date; {res.tracebacks} crashes; "
        f"{res.labeled} relabeled with the new sha256, the rest refused",
        res.ok,
    )
    assert res.tracebacks == 0, res.failures
    assert res.clean == res.total == flips, res.failures


# ---------------------------------------------------------------- row 8: sidecar fuzz

VALID = json.loads(sc.dumps(make_sidecar(n_queries=6, keyframes=(1, 4))))
PATHS = [
    ("keyframes", 0, "t_ns"),
    ("keyframes", 1, "step"),
    ("queries", 2, "t_ns"),
    ("queries", 0, "latency_ms"),
    ("episode", None, "end_ns"),
    ("review", None, "revision"),
    ("detector", None, "rate_hz"),
    ("keyframes", 0, "source"),
    ("queries", 3, "answer"),
]
NASTY = st.one_of(
    st.just(-1),
    st.just(2**64),
    st.just(math.nan),
    st.just(math.inf),
    st.just(None),
    st.just("7"),
    st.just(True),
    st.just([]),
    st.just({}),
    st.floats(allow_nan=True),
    st.integers(-(2**70), 2**70),
    st.text(max_size=4),
)


def _mutated(path: tuple[str, int | None, str], value: object) -> dict:
    obj = json.loads(json.dumps(VALID))
    top, idx, key = path
    target = obj[top] if idx is None else obj[top][idx]
    target[key] = value
    return obj


FUZZ_RUNS = 3000 if DENSE else 300


@settings(max_examples=FUZZ_RUNS, deadline=None)
@given(st.sampled_from(PATHS), NASTY)
def test_row8_mutated_fields_raise_only_sidecar_error(path, value) -> None:
    obj = _mutated(path, value)
    try:
        loaded = sc.sidecar_from_obj(obj)
    except SidecarError:
        return
    # Accepted: then it must be valid and survive a round trip exactly.
    assert sc.loads(sc.dumps(loaded)) == loaded


@pytest.mark.parametrize(
    "case", ["negative", "out_of_range", "duplicate", "nan", "huge", "unsorted", "bool_step"]
)
def test_row8_bad_keyframe_lists_are_rejected(case: str) -> None:
    obj = json.loads(json.dumps(VALID))
    kfs = obj["keyframes"]
    if case == "negative":
        kfs[0]["t_ns"] = -5
    elif case == "out_of_range":
        kfs[1]["t_ns"] = obj["episode"]["end_ns"] + 1
    elif case == "duplicate":
        kfs.append(dict(kfs[-1]))
    elif case == "nan":
        text = json.dumps(obj).replace('"step": 50', '"step": NaN', 1)
        with pytest.raises(SidecarError):
            sc.loads(text)
        return
    elif case == "huge":
        obj["keyframes"] = [{"t_ns": 0, "step": 0, "source": "vlm"}] * (sc.MAX_KEYFRAMES + 1)
    elif case == "unsorted":
        kfs.reverse()
    elif case == "bool_step":
        kfs[0]["step"] = True
    with pytest.raises(SidecarError):
        sc.sidecar_from_obj(obj)


def test_row8_figure(record_figure) -> None:
    record_figure(
        8,
        "sidecar fuzz",
        f"{FUZZ_RUNS:,} mutated sidecars + {FUZZ_RUNS:,} random "
        "byte strings + 7 bad keyframe lists: only SidecarError raised; "
        "load(dump(x)) == x for every accepted one",
    )


@settings(max_examples=FUZZ_RUNS, deadline=None)
@given(st.binary(max_size=2000))
def test_row8_random_bytes_only_raise_sidecar_error(data: bytes) -> None:
    with contextlib.suppress(SidecarError):
        sc.loads(data)
