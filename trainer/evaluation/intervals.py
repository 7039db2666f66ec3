"""Confidence intervals for success rates: pure and import-light (no torch, no simulator),
so reports and benchmarks that only tabulate results can use them too."""

from __future__ import annotations

import math


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval for k successes out of n (n > 0; n <= 0 gives the vacuous
    (0, 1)); `z` 1.96 is the 95% interval. Bounds are rates in [0, 1]."""
    if n <= 0:
        return (0.0, 1.0)
    p = k / n
    d = 1 + z * z / n
    c = (p + z * z / (2 * n)) / d
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / d
    return (max(0.0, c - h), min(1.0, c + h))
