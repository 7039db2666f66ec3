"""Reliability rows 1, 2 and 8: truncated and bit-flipped episodes, fuzzed sidecars.

The sweeps here sample offsets (the first and last 256 bytes plus random ones);
`scripts/reliability_report.py` runs them at every offset and writes docs/reliability.md.
"""

from __future__ import annotations

import contextlib
import json
import math
import random
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from data_schemas import sidecar as sc
from data_schemas.errors import SidecarError
from tests.episode_factory import FORMATS
from tests.reliability.conftest import DENSE
from tests.reliability.sweeps import bitflip_sweep, truncation_sweep
from tests.support.sidecars import make_sidecar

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


@settings(max_examples=FUZZ_RUNS, deadline=None)
@given(st.binary(max_size=2000))
def test_row8_random_bytes_only_raise_sidecar_error(data: bytes) -> None:
    with contextlib.suppress(SidecarError):
        sc.loads(data)


BAD_KEYFRAME_CASES = (
    "negative",
    "out_of_range",
    "duplicate",
    "nan",
    "huge",
    "unsorted",
    "bool_step",
)


def _bad_keyframes_rejected(case: str) -> bool:
    """Whether the sidecar with the bad keyframe list `case` is refused with SidecarError
    (any other exception propagates)."""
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
        try:
            sc.loads(text)
        except SidecarError:
            return True
        return False
    elif case == "huge":
        obj["keyframes"] = [{"t_ns": 0, "step": 0, "source": "vlm"}] * (sc.MAX_KEYFRAMES + 1)
    elif case == "unsorted":
        kfs.reverse()
    elif case == "bool_step":
        kfs[0]["step"] = True
    try:
        sc.sidecar_from_obj(obj)
    except SidecarError:
        return True
    return False


@pytest.mark.parametrize("case", BAD_KEYFRAME_CASES)
def test_row8_bad_keyframe_lists_are_rejected(case: str) -> None:
    assert _bad_keyframes_rejected(case)


#: Values a seeded sweep puts into sidecar fields (`NASTY`, without hypothesis).
NASTY_VALUES = (-1, 2**64, math.nan, math.inf, -math.inf, None, "7", True, [], {}, "", 0.5)


def test_row8_figure(record_figure) -> None:
    """The row's figure, measured: a seeded sweep of mutated sidecars and random byte
    strings (as many as the hypothesis tests above run) and the bad keyframe lists; only
    `SidecarError` may be raised and every accepted sidecar must round-trip exactly."""
    rng = random.Random(8)
    other: list[str] = []  # exceptions other than SidecarError
    accepted = broken_round_trips = 0
    for _ in range(FUZZ_RUNS):
        path = rng.choice(PATHS)
        value = rng.choice((*NASTY_VALUES, rng.randint(-(2**70), 2**70), rng.random() * 1e9))
        try:
            loaded = sc.sidecar_from_obj(_mutated(path, value))
        except SidecarError:
            pass
        except Exception as e:
            other.append(f"{path}={value!r}: {type(e).__name__}: {e}")
        else:
            accepted += 1
            broken_round_trips += sc.loads(sc.dumps(loaded)) != loaded
        try:
            sc.loads(rng.randbytes(rng.randrange(2000)))
        except SidecarError:
            pass
        except Exception as e:
            other.append(f"random bytes: {type(e).__name__}: {e}")
    refused = sum(_bad_keyframes_rejected(c) for c in BAD_KEYFRAME_CASES)
    ok = not other and not broken_round_trips and refused == len(BAD_KEYFRAME_CASES)
    record_figure(
        8,
        "sidecar fuzz",
        f"{FUZZ_RUNS:,} mutated sidecars + {FUZZ_RUNS:,} random byte strings + "
        f"{len(BAD_KEYFRAME_CASES)} bad keyframe lists ({refused} refused): "
        f"{len(other)} exceptions other than SidecarError; load(dump(x)) == x for "
        f"{accepted - broken_round_trips}/{accepted} accepted ones",
        ok,
    )
    assert not other, other[:5]
    assert broken_round_trips == 0
    assert refused == len(BAD_KEYFRAME_CASES)
