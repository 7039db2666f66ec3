"""Exposure policy of the review server: bind host, WebSocket Origin check, no share URL.

viser binds 0.0.0.0 by default, accepts WebSocket handshakes from any Origin and lets any
client ask for a public share-URL tunnel. The review app must do none of that:

- it binds 127.0.0.1 unless `--host` says otherwise (and then warns);
- every HTTP request must name this server in its `Host` header (defeats DNS rebinding),
  and every WebSocket handshake must carry an `Origin` equal to the server's own
  (`http://<host>:<port>`), else it is refused with 403 before a connection exists;
- the share-URL request handlers are removed, the share button is hidden, and any call to
  `request_share_url` is refused, so no outbound connection is ever made.

viser builds its websockets server inside a background thread with a `process_request`
hook of its own; there is no public way to add a check to it. `origin_guarded` wraps
`websockets.asyncio.server.serve` only while `ViserServer.__init__` runs (the constructor
returns once the socket is bound), and `start_server` verifies the guard is in place.
"""

from __future__ import annotations

import contextlib
import http
import ipaddress
import logging
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import viser
import websockets.asyncio.server as ws_server
from viser import _messages

from data_schemas.errors import BppError

log = logging.getLogger(__name__)

LOOPBACK_NAMES = frozenset({"127.0.0.1", "localhost", "::1"})
WILDCARD_HOSTS = frozenset({"0.0.0.0", "::", ""})
#: A header longer than this is refused outright (hostile clients).
MAX_HEADER_LEN = 1024

_patch_lock = threading.Lock()


class ExposureError(BppError):
    """The server could not be started with the required protections."""


def is_loopback(host: str) -> bool:
    """True for 127.0.0.0/8, ::1 and "localhost"."""
    if host.lower() == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def bind_warning(host: str) -> str | None:
    """The warning to print when `host` exposes the app beyond this machine, else None."""
    if is_loopback(host):
        return None
    return (
        f"warning: bpp-view listens on {host}, reachable from other machines; anyone who "
        "can reach it can edit keyframes. Use --host 127.0.0.1 unless you mean it."
    )


@dataclass(frozen=True)
class OriginPolicy:
    """Which `Host`/`Origin` host names a request may name.

    `allowed_hosts`: lower-case host names (no port). Empty means "any host name" (used for
    wildcard binds, where the machine's names cannot be listed); the Origin must then still
    equal the request's own `Host`, i.e. be same-origin.
    """

    allowed_hosts: frozenset[str]

    @staticmethod
    def for_bind(host: str) -> OriginPolicy:
        if host in WILDCARD_HOSTS:
            return OriginPolicy(frozenset())
        names = {host.lower().strip("[]")}
        if is_loopback(host):
            names |= LOOPBACK_NAMES
        return OriginPolicy(frozenset(names))

    def _host_ok(self, hostname: str | None) -> bool:
        if not hostname:
            return False
        return not self.allowed_hosts or hostname.lower() in self.allowed_hosts

    def refusal(self, headers: Any, local_port: int) -> str | None:
        """Why a request with `headers` (a websockets `Headers`) must be refused, or None.

        `local_port`: the port the request arrived on (the server's own).
        """
        host = _one(headers, "Host")
        if host is None:
            return "missing or repeated Host header"
        host_parts = _split_netloc("http://" + host)
        if host_parts is None or not self._host_ok(host_parts[0]) or host_parts[1] != local_port:
            return f"Host {host[:80]!r} is not this server"
        upgrade = (_one(headers, "Upgrade") or "").lower()
        if upgrade != "websocket":
            return None
        origin = _one(headers, "Origin")
        if origin is None:
            return "WebSocket handshake without a single Origin header"
        parts = urlsplit(origin) if len(origin) <= MAX_HEADER_LEN else None
        if parts is None or parts.scheme not in ("http", "https"):
            return f"Origin {origin[:80]!r} is not this server"
        origin_parts = _split_netloc(origin)
        if origin_parts is None or origin_parts != host_parts:
            return f"Origin {origin[:80]!r} is not this server"
        return None


def _one(headers: Any, name: str) -> str | None:
    values = headers.get_all(name)
    if len(values) != 1 or len(values[0]) > MAX_HEADER_LEN:
        return None
    return str(values[0])


def _split_netloc(url: str) -> tuple[str, int] | None:
    """(lower-case host name, port) of an http(s) URL; None when malformed."""
    try:
        parts = urlsplit(url)
        port = parts.port
    except ValueError:
        return None
    if parts.hostname is None or parts.path not in ("", "/") or parts.query or parts.username:
        return None
    if port is None:
        port = 443 if parts.scheme == "https" else 80
    return parts.hostname.lower(), port


@dataclass
class GuardStats:
    """What the guard did, for tests and logs."""

    installed: int = 0
    refused: int = 0
    share_requests_refused: int = 0


def _guard_process_request(
    policy: OriginPolicy, stats: GuardStats, inner: Callable[..., Any] | None
) -> Callable[..., Any]:
    def process_request(connection: Any, request: Any) -> Any:
        local = connection.local_address
        port = int(local[1]) if local else -1
        reason = policy.refusal(request.headers, port)
        if reason is not None:
            stats.refused += 1
            log.warning("bpp-view refused a request from %s: %s", connection.remote_address, reason)
            return connection.respond(http.HTTPStatus.FORBIDDEN, "Forbidden: " + reason + "\n")
        return None if inner is None else inner(connection, request)

    return process_request


@contextlib.contextmanager
def origin_guarded(policy: OriginPolicy, stats: GuardStats) -> Iterator[None]:
    """While active, websockets servers created in this process check Host and Origin."""
    with _patch_lock:
        original = ws_server.serve

        def guarded_serve(*args: Any, **kwargs: Any) -> Any:
            kwargs["process_request"] = _guard_process_request(
                policy, stats, kwargs.get("process_request")
            )
            stats.installed += 1
            return original(*args, **kwargs)

        ws_server.serve = guarded_serve  # type: ignore[assignment,misc]
        try:
            yield
        finally:
            ws_server.serve = original  # type: ignore[misc]


def disable_share_url(server: viser.ViserServer, stats: GuardStats) -> None:
    """Remove viser's share-URL handlers and refuse any programmatic request."""
    ws = server._websock_server
    for msg_cls in (_messages.ShareUrlRequest, _messages.ShareUrlDisconnect):
        if msg_cls in ws._incoming_handlers:
            ws.unregister_handler(msg_cls)

    def refuse_request(client_id: Any, msg: Any) -> None:
        stats.share_requests_refused += 1
        log.warning("bpp-view refused a share-URL request from client %s", client_id)

    ws.register_handler(_messages.ShareUrlRequest, refuse_request)

    def no_share_url(*_args: Any, **_kwargs: Any) -> None:
        stats.share_requests_refused += 1
        log.warning("bpp-view never opens a share URL")
        return None

    # An instance attribute shadows the method, also for viser's own internal callers.
    object.__setattr__(server, "request_share_url", no_share_url)
    server.gui.configure_theme(show_share_button=False)


class _QuietHandshakeFailures(logging.Filter):
    """Browsers open speculative sockets and close them unused; websockets logs each as a
    failed handshake with a traceback. Our own refusals are logged by this module."""

    def filter(self, record: logging.LogRecord) -> bool:
        return record.getMessage() != "opening handshake failed"


def start_server(
    host: str, port: int, label: str | None = None
) -> tuple[viser.ViserServer, GuardStats]:
    """A ViserServer bound to `host:port` with the Origin guard and no share URL.

    viser moves to the next free port when `port` is taken; read `server.get_port()`.
    Raises `ExposureError` when the guard could not be installed.
    """
    stats = GuardStats()
    ws_logger = logging.getLogger("websockets.server")
    if not any(isinstance(f, _QuietHandshakeFailures) for f in ws_logger.filters):
        ws_logger.addFilter(_QuietHandshakeFailures())
    with origin_guarded(OriginPolicy.for_bind(host), stats):
        server = viser.ViserServer(host=host, port=port, label=label, verbose=False)
    if stats.installed == 0:
        server.stop()
        raise ExposureError(
            "viser did not start its server through websockets' serve(); "
            "the Origin check cannot be installed. Pin viser==1.1.1."
        )
    disable_share_url(server, stats)
    return server, stats
