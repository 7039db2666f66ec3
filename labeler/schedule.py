"""The query schedule and rising-edge keyframes: pure functions (paper eq. 1).

The contract is docs/design.md, Labeling.

Query times are t_k = start + k / rate for k = 0, 1, ... while t_k <= end. Keyframes are
rising edges: k with phi(t_k) = YES and phi(t_{k-1}) = NO, phi before the first query counting
as NO. An `unknown` answer holds the previous value, so it never creates or hides an edge by
itself. A task may keep only the first N keyframes.
"""

from __future__ import annotations

from collections.abc import Sequence

from data_schemas.sidecar import Answer

NS_PER_S = 1_000_000_000


def query_times(start_ns: int, end_ns: int, rate_hz: float) -> list[int]:
    """Query times in [start_ns, end_ns], ns: start + round(k * 1e9 / rate_hz).

    Computed from k (not by accumulating a period) so long episodes do not drift.
    """
    if rate_hz <= 0:
        raise ValueError(f"rate must be positive, got {rate_hz}")
    if end_ns < start_ns:
        return []
    out: list[int] = []
    k = 0
    while True:
        t = start_ns + round(k * NS_PER_S / rate_hz)
        if t > end_ns:
            return out
        out.append(t)
        k += 1


def effective_answers(answers: Sequence[Answer]) -> list[bool]:
    """phi per query with `unknown` holding the previous value (NO before the first query)."""
    held = False
    out = []
    for a in answers:
        if a == "yes":
            held = True
        elif a == "no":
            held = False
        out.append(held)
    return out


def rising_edges(answers: Sequence[Answer], cap: int | None = None) -> list[int]:
    """Indices k of the rising edges of `answers`, the first `cap` of them when given."""
    edges = []
    prev = False
    for k, now in enumerate(effective_answers(answers)):
        if now and not prev:
            edges.append(k)
            if cap is not None and len(edges) >= cap:
                break
        prev = now
    return edges
