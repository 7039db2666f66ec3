"""benchmarks/layout_lookup_probe.py: the control's lookup data and a short probe run."""

from __future__ import annotations

import numpy as np

from tests.support.benchmarks import load_benchmark


def test_each_row_targets_the_slot_of_its_press_digit() -> None:
    probe = load_benchmark("layout_lookup_probe")
    x, y = probe.lookup_data(np.random.default_rng(3), 4)
    assert x.shape == (28, 7 + 36) and y.shape == (28,)
    for row, slot in zip(x, y, strict=True):
        count = int(np.argmax(row[:7]))
        digit = int(probe.PASSWORD[count])
        layout = row[7:].reshape(4, 9)
        assert layout[digit - 1, slot] == 1.0  # the slot the layout gives that digit


def test_a_short_probe_reports_accuracies() -> None:
    probe = load_benchmark("layout_lookup_probe")
    ((step, acc, all7),) = probe.train_probe(16, 50, 10, (50,))
    assert step == 50 and acc.shape == (7,)
    assert ((acc >= 0) & (acc <= 1)).all() and 0 <= all7 <= 1
