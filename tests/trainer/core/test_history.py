"""Latency masking and naive windows: properties over arbitrary times."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from data_schemas.tasks import BUILTIN_TASKS
from trainer.core.history import (
    NS,
    data_horizon,
    latency_mask,
    naive_window,
    task_window,
    window_size,
)

times = st.lists(st.integers(0, 100 * NS), max_size=20).map(sorted)


@given(times, st.integers(0, 100 * NS), st.integers(0, 10 * NS))
def test_latency_mask_never_returns_a_keyframe_later_than_t_minus_delta(kfs, t, delta):
    out = latency_mask(kfs, t, delta)
    assert all(k <= t - delta for k in out)
    # ... and keeps every keyframe that is old enough, in order.
    assert out == [k for k in kfs if k <= t - delta]


def test_latency_mask_boundary_is_inclusive_and_rejects_negative_latency():
    assert latency_mask([1 * NS, 2 * NS], 5 * NS, 3 * NS) == [1 * NS, 2 * NS]
    assert latency_mask([1 * NS, 2 * NS + 1], 5 * NS, 3 * NS) == [1 * NS]
    with pytest.raises(ValueError):
        latency_mask([0], 0, -1)


@given(
    st.integers(0, 50 * NS), st.integers(0, 100 * NS), st.floats(0.1, 40.0), st.floats(0.1, 10.0)
)
def test_naive_window_never_crosses_the_episode_start(start, dt, horizon, stride):
    t = start + dt
    ts, valid = naive_window(t, horizon, stride, start)
    assert ts.shape == valid.shape == (window_size(horizon, stride),)
    assert (ts >= start).all()
    assert (ts <= t).all()
    # valid exactly where the strided time is inside the episode; strictly increasing there.
    raw = t - np.arange(ts.size, 0, -1) * round(stride * NS)
    assert (valid == (raw >= start)).all()
    assert (np.diff(ts[valid]) > 0).all()
    assert (ts[~valid] == start).all()


def test_paper_history_parameters():
    sizes = {n: window_size(*task_window(t)) for n, t in BUILTIN_TASKS.items()}
    assert sizes["drawer_search"] == 5 and sizes["fixed_password"] == 4
    assert sizes["ingredient_insertion"] == 5 and sizes["stacking_puzzle"] == 5
    assert task_window(BUILTIN_TASKS["drawer_search"], 10.0, None) == (10.0, 5.0)


@given(st.lists(st.floats(0.1, 200.0), min_size=1, max_size=30), st.floats(0.1, 10.0))
def test_data_horizon_is_whole_strides_covering_most_episodes(durations, stride):
    h = data_horizon(durations, stride)
    n = h / stride
    assert abs(n - round(n)) < 1e-6 and round(n) >= 1
    covered = sum(d <= h + 1e-6 for d in durations) / len(durations)
    assert covered >= 0.9


def test_data_horizon_covers_the_password_demos_where_the_paper_table_does_not():
    # variable_password demos last 11-14 s with presses ~3 s apart; the paper's 4 s window
    # cannot hold the first press when the last digit is chosen.
    h = data_horizon([11.1, 12.4, 13.6, 12.8], 1.0)
    assert h >= 13.0 and window_size(h, 1.0) >= 13
    assert BUILTIN_TASKS["variable_password"].history_horizon_s == 4.0


def test_default_latency_follows_the_labeling_detector():
    """Local detectors answer in milliseconds, so their labels train with no mask; any
    remote VLM (or an unknown backend) gets the paper's 3 s."""
    from trainer.core.history import default_latency

    assert default_latency([("stub", None)]) == 0.0
    assert default_latency([("stub", None), ("distilled", None)]) == 0.0
    assert default_latency([("detector", None)]) == 0.0  # its old name, in older sidecars
    assert default_latency([("gemini", None)]) == 3.0
    assert default_latency([("stub", None), ("openai", None)]) == 3.0
    assert default_latency([("no_such_backend", None)]) == 3.0
    assert default_latency([]) == 3.0


def test_default_latency_counts_a_loopback_server_as_local():
    """An OpenAI-compatible server on this machine answers like a local detector; one
    elsewhere, or a Gemini base URL (a proxy in front of Google's API), is remote."""
    from trainer.core.history import default_latency

    here = "http://127.0.0.1:8000/v1"
    assert default_latency([("openai", here)]) == 0.0
    assert default_latency([("stub", None), ("openai", "http://[::1]:8000/v1")]) == 0.0
    assert default_latency([("openai", "http://localhost:11434/v1")]) == 0.0
    assert default_latency([("openai", "http://10.0.0.7:8000/v1")]) == 3.0
    assert default_latency([("openai", None)]) == 3.0
    assert default_latency([("gemini", here)]) == 3.0
    assert default_latency([("openai", here), ("gemini", None)]) == 3.0
