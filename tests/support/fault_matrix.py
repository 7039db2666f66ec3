"""The HTTP fault matrix every remote backend must classify.

Each case pairs a `Fault` the fake servers can play with the error the backend must raise
for it: its class, the HTTP status it records and the Retry-After it parsed. Shared by the
backend tests and the engine's reliability tests.
"""

from __future__ import annotations

from dataclasses import dataclass

from labeler.vlm.base import AuthError, RequestRejected, RetryableError, VlmError
from tests.support.vlm_servers import Fault

#: Seconds after the reply the HTTP-date Retry-After case points at.
DATE_AHEAD_S = 120.0


@dataclass(frozen=True)
class Case:
    """`fault` played once must raise `error` with `status` and about `retry_after` seconds."""

    id: str
    fault: Fault
    error: type[VlmError]
    status: int | None = None
    retry_after: float | None = None


MATRIX: tuple[Case, ...] = (
    Case("408", Fault.http(408), RetryableError, 408),
    Case("429", Fault.http(429), RetryableError, 429),
    Case("429-retry-after-s", Fault.http(429, retry_after="7"), RetryableError, 429, 7.0),
    Case(
        "429-retry-after-date",
        Fault.http(429, retry_after_date_in_s=DATE_AHEAD_S),
        RetryableError,
        429,
        DATE_AHEAD_S,
    ),
    Case("500", Fault.http(500), RetryableError, 500),
    Case("502", Fault.http(502), RetryableError, 502),
    Case("503-retry-after", Fault.http(503, retry_after="2"), RetryableError, 503, 2.0),
    Case("504", Fault.http(504), RetryableError, 504),
    Case("reset", Fault.reset(), RetryableError),
    Case("invalid-json", Fault.invalid_json(), RetryableError),
    Case("empty", Fault.empty(), RetryableError),
    Case("400", Fault.http(400), RequestRejected),
    Case("404", Fault.http(404), RequestRejected),
    Case("413", Fault.http(413), RequestRejected),
    Case("422", Fault.http(422), RequestRejected),
    Case("401", Fault.http(401), AuthError),
    Case("403", Fault.http(403), AuthError),
)
