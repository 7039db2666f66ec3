"""Pure helpers of labeler/vlm/http_errors.py: status classes, Retry-After, safe messages."""

from __future__ import annotations

import email.utils

import pytest
from hypothesis import given
from hypothesis import strategies as st

from labeler.vlm.base import AuthError, RequestRejected, RetryableError
from labeler.vlm.http_errors import (
    MAX_RETRY_AFTER_S,
    classify_status,
    one_line,
    origin,
    parse_duration,
    parse_retry_after,
)

NOW = 1_800_000_000.0


@pytest.mark.parametrize(
    ("status", "cls"),
    [
        (408, RetryableError),
        (409, RetryableError),
        (425, RetryableError),
        (429, RetryableError),
        (500, RetryableError),
        (503, RetryableError),
        (529, RetryableError),
        (400, RequestRejected),
        (404, RequestRejected),
        (413, RequestRejected),
        (418, RequestRejected),
        (422, RequestRejected),
        (401, AuthError),
        (403, AuthError),
    ],
)
def test_status_classes(status: int, cls: type) -> None:
    err = classify_status("x", status, key_hint="check X_KEY")
    assert type(err) is cls
    if isinstance(err, RetryableError):
        assert err.status == status


def test_auth_message_names_the_variable_and_drops_the_server_detail() -> None:
    err = classify_status(
        "openai", 401, detail="Incorrect API key provided: sk-abc***xyz", key_hint="check K"
    )
    assert "check K" in str(err) and "sk-abc" not in str(err)


def test_detail_is_one_line_redacted_and_bounded() -> None:
    err = classify_status(
        "g", 500, detail="boom\nkey=SECRET123\n" + "x" * 500, key_hint="", secret="SECRET123"
    )
    text = str(err)
    assert "\n" not in text and "SECRET123" not in text and len(text) < 200


@pytest.mark.parametrize(
    ("headers", "expected"),
    [
        ({"Retry-After": "7"}, 7.0),
        ({"retry-after": " 1.5 "}, 1.5),
        ({"Retry-After": "-3"}, 0.0),
        ({"Retry-After": "99999999"}, MAX_RETRY_AFTER_S),
        ({"Retry-After": email.utils.formatdate(NOW + 30, usegmt=True)}, 30.0),
        ({"Retry-After": email.utils.formatdate(NOW - 30, usegmt=True)}, 0.0),
        ({"Retry-After": "soon"}, None),
        ({"Retry-After": "nan"}, None),
        ({"retry-after-ms": "250", "Retry-After": "9"}, 0.25),
        ({"retry-after-ms": "bad", "Retry-After": "9"}, 9.0),
        ({}, None),
        (None, None),
    ],
)
def test_retry_after(headers: dict[str, str] | None, expected: float | None) -> None:
    got = parse_retry_after(headers, now=NOW)
    assert got == (pytest.approx(expected) if expected is not None else None)


@given(st.text(max_size=60))
def test_retry_after_never_raises_and_stays_in_range(value: str) -> None:
    got = parse_retry_after({"Retry-After": value}, now=NOW)
    assert got is None or 0.0 <= got <= MAX_RETRY_AFTER_S


def test_duration_and_origin() -> None:
    assert parse_duration("17s") == 17.0 and parse_duration("0.5s") == 0.5
    assert parse_duration("17") is None and parse_duration(17) is None
    assert origin("https://user:pw@host:8000/v1/x?key=1") == "https://host:8000"
    assert origin("not a url") == "<url>"
    assert one_line("a\n  b\tc", limit=10) == "a b c"
