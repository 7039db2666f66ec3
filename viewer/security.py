"""Exposure policy of the review server: bind host, WebSocket Origin check, no share URL.

viser binds 0.0.0.0 by default, accepts WebSocket handshakes from any Origin and lets any
client ask for a public share-URL tunnel. The review app must do none of that:

- it binds 127.0.0.1 unless `--host` says otherwise (and then warns); an address it cannot
  bind (not on this machine, `host:port` typed into `--host`) fails at once, naming it;
- every HTTP request must name this server in its `Host` header (defeats DNS rebinding),
  whatever the bind: for loopback its loopback names, otherwise this machine's host name,
  the bound address (for a wildcard bind, any address of this machine) or a name given
  with `--allow-host`; every WebSocket handshake must carry an `Origin` equal to the
  server's own (`http://<host>:<port>`), else it is refused with 403 before a connection
  exists;
- the share-URL request handlers are removed, the share button is hidden, and any call to
  `request_share_url` is refused, so no outbound connection is ever made.

viser builds its websockets server inside a background thread with a `process_request`
hook of its own; there is no public way to add a check to it. `origin_guarded` wraps
`websockets.asyncio.server.serve` only while `ViserServer.__init__` runs (the constructor
returns once the socket is bound), and `start_server` verifies the guard is in place.
"""

from __future__ import annotations

import contextlib
import errno
import functools
import http
import ipaddress
import logging
import socket
import threading
from collections.abc import Callable, Iterable, Iterator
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
#: How long viser may take to bind before `start_server` gives up, s.
START_TIMEOUT_S = 30.0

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


def machine_names() -> frozenset[str]:
    """This machine's host name and fully qualified name, lower case."""
    names = {socket.gethostname(), socket.getfqdn()}
    return frozenset(n.lower() for n in names if n)


@functools.lru_cache(maxsize=512)
def is_local_address(host: str) -> bool:
    """True when `host` is an IP address literal of this machine (it can be bound)."""
    try:
        ip = ipaddress.ip_address(host.strip("[]"))
    except ValueError:
        return False
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.bind((str(ip), 0))
    except OSError:
        return False
    return True


@dataclass(frozen=True)
class OriginPolicy:
    """Which `Host`/`Origin` host names a request may name.

    `allowed_hosts`: lower-case host names (no port). `local_addresses`: also any IP
    literal that is an address of this machine (wildcard binds, where the addresses the
    server answers on cannot be listed up front). The Origin must in every case equal the
    request's own `Host`, i.e. be same-origin.
    """

    allowed_hosts: frozenset[str]
    local_addresses: bool = False

    @staticmethod
    def for_bind(host: str, allow_hosts: Iterable[str] = ()) -> OriginPolicy:
        names = {h.lower().strip("[]") for h in allow_hosts if h}
        if is_loopback(host):
            return OriginPolicy(frozenset(names | {host.lower().strip("[]")} | LOOPBACK_NAMES))
        names |= machine_names()
        if host in WILDCARD_HOSTS:
            return OriginPolicy(frozenset(names | LOOPBACK_NAMES), local_addresses=True)
        return OriginPolicy(frozenset(names | {host.lower().strip("[]")}))

    def _host_ok(self, hostname: str | None) -> bool:
        if not hostname:
            return False
        name = hostname.lower()
        return name in self.allowed_hosts or (self.local_addresses and is_local_address(name))

    def refusal(self, headers: Any, local_port: int) -> str | None:
        """Why a request with `headers` (a websockets `Headers`) must be refused, or None.

        `local_port`: the port the request arrived on (the server's own).
        """
        host = _one(headers, "Host")
        if host is None:
            return "missing or repeated Host header"
        host_parts = _split_netloc("http://" + host)
        if host_parts is None or not self._host_ok(host_parts[0]) or host_parts[1] != local_port:
            return (
                f"Host {host[:80]!r} is not this server (a name it is reached by can be "
                "allowed with bpp-view --allow-host NAME)"
            )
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


def check_bind(host: str, port: int) -> None:
    """Fail at once, naming the problem, when `host` cannot be listened on.

    viser retries the next port on any bind error and waits forever when none works, so an
    address that is not on this machine (or `127.0.0.1:8080` given as the host) would hang.
    A port in use is fine: viser moves to the next free one.
    """
    if host.count(":") == 1 and host.rsplit(":", 1)[1].isdigit():
        h, p = host.rsplit(":", 1)
        raise ExposureError(f"--host {host}: give the address alone: --host {h} --port {p}")
    if not 0 <= port <= 65535:
        raise ExposureError(f"--port {port}: must be 0..65535")
    try:
        infos = socket.getaddrinfo(
            host.strip("[]") or None, None, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )
    except (socket.gaierror, UnicodeError) as e:
        raise ExposureError(f"--host {host}: cannot resolve it ({e}); pass an address") from None
    family, _, _, _, addr = infos[0]
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((addr[0], 0))
        except OSError as e:
            why = (
                "not an address of this machine"
                if e.errno == errno.EADDRNOTAVAIL
                else (e.strerror or str(e))
            )
            raise ExposureError(
                f"--host {host}: cannot listen on {addr[0]} ({why}); pass one of this "
                "machine's addresses, 127.0.0.1 or 0.0.0.0"
            ) from None


def start_server(
    host: str, port: int, label: str | None = None, allow_hosts: Iterable[str] = ()
) -> tuple[viser.ViserServer, GuardStats]:
    """A ViserServer bound to `host:port` with the Host/Origin guard and no share URL.

    viser moves to the next free port when `port` is taken; read `server.get_port()`.
    `allow_hosts`: extra names a request's Host may give (a DNS name or proxy in front).
    Raises `ExposureError` when the address cannot be bound or the guard could not be
    installed; never waits more than `START_TIMEOUT_S`.
    """
    check_bind(host, port)
    stats = GuardStats()
    ws_logger = logging.getLogger("websockets.server")
    if not any(isinstance(f, _QuietHandshakeFailures) for f in ws_logger.filters):
        ws_logger.addFilter(_QuietHandshakeFailures())
    made: list[viser.ViserServer] = []
    failed: list[BaseException] = []

    def make() -> None:
        try:
            with origin_guarded(OriginPolicy.for_bind(host, allow_hosts), stats):
                made.append(viser.ViserServer(host=host, port=port, label=label, verbose=False))
        except BaseException as e:  # reported below, in the caller's thread
            failed.append(e)

    worker = threading.Thread(target=make, name="bpp-view-start", daemon=True)
    worker.start()
    worker.join(START_TIMEOUT_S)
    if failed:
        raise ExposureError(f"cannot start the server on {host}:{port} ({failed[0]})")
    if not made:
        raise ExposureError(
            f"cannot listen on {host} near port {port}: no port could be bound within "
            f"{START_TIMEOUT_S:g} s"
        )
    server = made[0]
    if stats.installed == 0:
        server.stop()
        raise ExposureError(
            "viser did not start its server through websockets' serve(); "
            "the Origin check cannot be installed. Pin viser==1.1.1."
        )
    disable_share_url(server, stats)
    return server, stats
