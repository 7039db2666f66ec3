"""What the fake VLM servers do per request (`Fault`) and what they record (`ReceivedRequest`).

A fault script is a list of `Fault`s consumed in arrival order (then "ok") or a callable
`(index, request) -> Fault | None` (None means "ok"); `storm()` builds a timed one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

#: Put this in the prompt to make the default answer "YES" (otherwise "NO").
YES_MARKER = "[fake:yes]"
#: What a "garbage" fault answers unless it carries its own text.
GARBAGE_TEXT = "The robot arm is visible; the drawer is partly out of frame."
FaultKind = Literal["ok", "status", "reset", "hang", "invalid_json", "empty", "garbage"]


@dataclass(frozen=True)
class Fault:
    """What the server does with one request.

    kind: "ok" (answer normally; `text` overrides the answer); "status" (HTTP `status` with an
    error body and optional `retry_after` header value, seconds or HTTP date, or
    `retry_after_date_in_s`, an HTTP date that many seconds after the reply; `retry_delay`
    adds Gemini's RetryInfo body detail, e.g. "7s"; `headers` adds more); "reset" (TCP RST,
    no response); "hang" (never answer; the connection is dropped when the client gives up);
    "invalid_json" (200 with a truncated JSON body); "empty" (200 without candidates /
    choices); "garbage" (200 with `text` or `GARBAGE_TEXT` as the answer).
    """

    kind: FaultKind = "ok"
    status: int = 200
    retry_after: str | None = None
    retry_after_date_in_s: float | None = None
    retry_delay: str | None = None
    text: str | None = None
    headers: tuple[tuple[str, str], ...] = ()

    @classmethod
    def ok(cls, text: str | None = None) -> Fault:
        return cls("ok", text=text)

    @classmethod
    def http(
        cls,
        status: int,
        retry_after: str | float | None = None,
        retry_after_date_in_s: float | None = None,
        retry_delay: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> Fault:
        ra = None if retry_after is None else str(retry_after)
        extra = tuple((headers or {}).items())
        return cls(
            "status",
            status=status,
            retry_after=ra,
            retry_after_date_in_s=retry_after_date_in_s,
            retry_delay=retry_delay,
            headers=extra,
        )

    @classmethod
    def reset(cls) -> Fault:
        return cls("reset")

    @classmethod
    def hang(cls) -> Fault:
        return cls("hang")

    @classmethod
    def invalid_json(cls) -> Fault:
        return cls("invalid_json")

    @classmethod
    def empty(cls) -> Fault:
        return cls("empty")

    @classmethod
    def garbage(cls, text: str = GARBAGE_TEXT) -> Fault:
        return cls("garbage", text=text)


@dataclass(frozen=True)
class ReceivedRequest:
    """One request as the server decoded it.

    index: arrival order from 0; t: arrival time, `time.monotonic()` s; headers: lower-case
    names; model: from the path (gemini) or the body (openai); texts: the text parts in
    order; images: decoded image bytes in order (empty when the server does not record
    images); n_images: how many images arrived; body: the JSON body (None when images are
    not recorded, to bound memory); answer: the text answered (None for faults without one).
    """

    index: int
    t: float
    method: str
    path: str
    headers: dict[str, str]
    model: str
    texts: tuple[str, ...]
    images: tuple[bytes, ...]
    n_images: int
    body: dict[str, Any] | None
    fault: Fault
    answer: str | None
    tokens_in: int
    tokens_out: int

    @property
    def prompt(self) -> str:
        """All text parts joined by newlines."""
        return "\n".join(self.texts)


AnswerFn = Callable[[ReceivedRequest], str]
FaultScript = Sequence[Fault] | Callable[[int, ReceivedRequest], Fault | None]


def storm(fault: Fault, seconds: float) -> Callable[[int, ReceivedRequest], Fault | None]:
    """A fault script playing `fault` for every request in the next `seconds`, then ok.

    E.g. `server.set_faults(storm(Fault.http(429), 30.0))` for a 30 s rate-limit storm.
    """
    until = time.monotonic() + seconds

    def script(index: int, request: ReceivedRequest) -> Fault | None:
        return fault if request.t < until else None

    return script


def default_answer(request: ReceivedRequest) -> str:
    return "YES" if any(YES_MARKER in t for t in request.texts) else "NO"
