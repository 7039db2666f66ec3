"""HTTP plumbing shared by the remote backends: failure classification, pooled clients.

Both SDKs raise their own exception trees; these helpers turn an HTTP status, its headers
and a short server message into the engine's error types of `labeler.vlm.base`:

- 408, 409, 425, 429 and every 5xx -> `RetryableError` (with `retry_after` from the
  `Retry-After` / `retry-after-ms` headers, seconds or HTTP date, and `status`);
- 401, 403 -> `AuthError`, whose message names the environment variable to check;
- any other status -> `RequestRejected` (400, 404, 413, 422, ...).

Every message is one line, is cut to a bounded length and never contains the API key
(it is redacted should a server echo it).

`LoopSession` holds an SDK client with its pooled httpx2 client for one event loop: pooled
connections belong to the loop that opened them, so a backend asked from a new loop (a
second `asyncio.run`) gets a fresh pair instead of "Event loop is closed".
"""

from __future__ import annotations

import asyncio
import email.utils
import re
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Generic, TypeVar

from labeler.vlm.base import AuthError, RequestRejected, RetryableError, VlmError

#: Statuses worth another attempt: timeouts, conflicts, rate limits, server errors.
RETRYABLE_STATUSES = frozenset({408, 409, 425, 429})
AUTH_STATUSES = frozenset({401, 403})
#: Longest server-provided detail kept in a message, characters.
MAX_DETAIL_CHARS = 160
#: Longest wait honoured from a Retry-After header, s (a broken server can send years).
MAX_RETRY_AFTER_S = 3600.0

#: Idle keep-alive connections kept per client: enough for the engine's in-flight limits.
MAX_KEEPALIVE = 512
#: Hosts never sent through an environment proxy.
LOOPBACK_HOSTS = ("127.0.0.1", "localhost", "[::1]")

_SPACES = re.compile(r"\s+")

if TYPE_CHECKING:
    import httpx2

T = TypeVar("T")


def one_line(text: str, secret: str | None = None, limit: int = MAX_DETAIL_CHARS) -> str:
    """`text` collapsed to one line, at most `limit` characters, with `secret` redacted."""
    if secret:
        text = text.replace(secret, "***")
    flat = _SPACES.sub(" ", text).strip()
    return flat if len(flat) <= limit else flat[: limit - 3] + "..."


def parse_retry_after(headers: Mapping[str, str] | None, now: float | None = None) -> float | None:
    """Seconds to wait from `retry-after-ms` or `Retry-After` (delta-seconds or HTTP date).

    `headers` is case-insensitive as httpx gives it (plain dicts are searched without case);
    `now` is the Unix time an HTTP date is measured from (default: the clock). Returns None
    when absent or unreadable; values are clamped to [0, MAX_RETRY_AFTER_S].
    """
    if not headers:
        return None
    lowered = {k.lower(): v for k, v in headers.items()}
    ms = lowered.get("retry-after-ms")
    if ms is not None:
        try:
            return _clamp(float(ms) / 1000.0)
        except ValueError:
            pass
    value = lowered.get("retry-after")
    if value is None:
        return None
    value = value.strip()
    try:
        return _clamp(float(value))
    except ValueError:
        pass
    try:
        when = email.utils.parsedate_to_datetime(value)
    except (TypeError, ValueError, IndexError):
        return None
    if when.tzinfo is None:  # RFC 9110 dates are GMT; an offset-less one is read as such
        return None
    return _clamp(when.timestamp() - (time.time() if now is None else now))


def _clamp(seconds: float) -> float | None:
    if seconds != seconds:  # NaN
        return None
    return min(max(seconds, 0.0), MAX_RETRY_AFTER_S)


def parse_duration(text: object) -> float | None:
    """A google.protobuf.Duration in JSON form ("17s", "0.5s") as seconds, else None."""
    if not isinstance(text, str) or not text.endswith("s"):
        return None
    try:
        return _clamp(float(text[:-1]))
    except ValueError:
        return None


def classify_status(
    backend: str,
    status: int,
    *,
    detail: str = "",
    retry_after: float | None = None,
    key_hint: str,
    secret: str | None = None,
) -> VlmError:
    """The engine error for an HTTP `status` answered by `backend`'s server.

    `detail`: the server's short message (redacted and cut here); `key_hint`: the sentence
    telling the user which variable holds the key, used for 401/403 (the server's detail is
    left out there: some providers echo part of the key back).
    """
    if status in AUTH_STATUSES:
        what = "refused the API key" if status == 401 else "denied access with this API key"
        return AuthError(f"{backend}: HTTP {status}: the server {what}; {key_hint}")
    text = f"{backend}: HTTP {status}"
    if detail:
        text += f": {one_line(detail, secret)}"
    if status in RETRYABLE_STATUSES or 500 <= status <= 599:
        return RetryableError(text, retry_after=retry_after, status=status)
    return RequestRejected(text)


def origin(url: str) -> str:
    """`scheme://host[:port]` of `url`, without user info, path or query (safe to print)."""
    m = re.match(r"^([a-zA-Z][a-zA-Z0-9+.-]*://)(?:[^@/]*@)?([^/?#]*)", url)
    return f"{m.group(1)}{m.group(2)}" if m else "<url>"


def pooled_http_client() -> httpx2.AsyncClient:
    """The async HTTP client both SDKs are given.

    No cap on connections (the engine bounds requests in flight; httpx2's default of 100,
    with 20 kept alive, would queue or reconnect at higher concurrency). Timeouts here are
    only a backstop: each request carries its own and the backends cut at `timeout_s`.
    asyncio sets TCP_NODELAY on every TCP socket it opens, so no socket option is needed.
    Proxies come from the environment as usual, except for loopback servers (a local vLLM
    or Ollama), which are always reached directly.
    """
    import httpx2

    return httpx2.AsyncClient(
        limits=httpx2.Limits(max_connections=None, max_keepalive_connections=MAX_KEEPALIVE),
        timeout=httpx2.Timeout(600.0, connect=30.0),
        follow_redirects=False,
        mounts={f"all://{host}": None for host in LOOPBACK_HOSTS},
    )


@dataclass
class LoopSession(Generic[T]):
    """An SDK client `sdk` using `http`, bound to `loop` (None until first used)."""

    http: httpx2.AsyncClient
    sdk: T
    loop: asyncio.AbstractEventLoop | None = None


def new_session(make_sdk: Callable[[httpx2.AsyncClient], T]) -> LoopSession[T]:
    """A fresh pooled HTTP client and the SDK client `make_sdk` builds on it."""
    http = pooled_http_client()
    return LoopSession(http=http, sdk=make_sdk(http))


def session_for_loop(
    current: LoopSession[T], make_sdk: Callable[[httpx2.AsyncClient], T]
) -> LoopSession[T]:
    """`current` if it may serve the running loop (binding it on first use), else a new one.

    A session left behind by a finished loop is dropped, not closed: its sockets belong to
    that loop and are released when it is garbage-collected.
    """
    loop = asyncio.get_running_loop()
    if current.loop is None:
        current.loop = loop
    if current.loop is loop:
        return current
    fresh = new_session(make_sdk)
    fresh.loop = loop
    return fresh


def transport_error(
    backend: str, where: str, e: BaseException, secret: str | None = None
) -> VlmError | None:
    """The engine error for an exception below HTTP (connection, protocol), else None.

    A URL the client cannot use is rejected (retrying cannot help); resets, refused
    connections, protocol errors and timeouts are retryable.
    """
    import httpx2

    name = type(e).__name__
    if isinstance(e, httpx2.UnsupportedProtocol | httpx2.InvalidURL):
        return RequestRejected(f"{backend}: cannot use the server URL ({name}); check --base-url")
    if isinstance(e, httpx2.TimeoutException):
        return RetryableError(f"{backend}: {name} talking to {where}")
    if isinstance(e, httpx2.RequestError | OSError | EOFError):
        detail = one_line(str(e), secret, limit=80)
        return RetryableError(
            f"{backend}: {name} talking to {where}" + (f": {detail}" if detail else "")
        )
    return None
