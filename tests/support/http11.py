"""Minimal HTTP/1.1 server-side framing for the fakes: keep-alive requests, JSON replies.

Also `client_nodelay`, which reads TCP_NODELAY off this process's client sockets.
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
from dataclasses import dataclass
from http import HTTPStatus

#: Largest request body accepted, bytes.
MAX_BODY = 64 << 20
#: StreamReader buffer limit (longest header line), bytes.
STREAM_LIMIT = 1 << 20


class ProtocolError(Exception):
    """The client did not speak HTTP/1.1 (answered with 400, then the connection closes)."""


@dataclass
class Request:
    """One parsed request: header names lower-case, body de-chunked."""

    method: str
    path: str
    version: str
    headers: dict[str, str]
    body: bytes


def client_nodelay(port: int) -> list[bool]:
    """TCP_NODELAY of every open socket of this process connected to 127.0.0.1:`port`.

    Lets a test check the client side of a connection (the SDK's pool) without reaching
    into its internals. Sockets are found through /proc/self/fd (a dup shares the socket's
    options), or among live objects where /proc is missing.
    """
    socks: list[socket.socket] = []
    try:
        fds = [int(fd) for fd in os.listdir("/proc/self/fd")]
        owned = True
    except OSError:
        import gc

        fds, owned = [], False
        socks = [o for o in gc.get_objects() if isinstance(o, socket.socket)]
    for fd in fds:
        with contextlib.suppress(OSError):
            socks.append(socket.fromfd(fd, socket.AF_INET, socket.SOCK_STREAM))
    flags = []
    for sock in socks:
        try:
            if sock.family == socket.AF_INET and sock.getpeername()[1] == port:
                flags.append(bool(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY)))
        except (OSError, IndexError):
            pass
        finally:
            if owned:
                sock.close()  # our dup only
    return flags


def wants_close(req: Request) -> bool:
    conn = req.headers.get("connection", "").lower()
    return conn == "close" or (req.version == "HTTP/1.0" and conn != "keep-alive")


async def read_request(reader: asyncio.StreamReader) -> Request | None:
    """One request from a keep-alive connection; None at a clean end of stream."""
    line = await reader.readline()
    if not line:
        return None
    parts = line.decode("latin-1").rstrip("\r\n").split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        raise ProtocolError(f"bad request line {line[:80]!r}")
    method, path, version = parts
    headers: dict[str, str] = {}
    while True:
        h = await reader.readline()
        if not h:
            raise asyncio.IncompleteReadError(b"", None)
        if h in (b"\r\n", b"\n"):
            break
        name, sep, value = h.decode("latin-1").partition(":")
        if not sep:
            raise ProtocolError(f"bad header line {h[:80]!r}")
        headers[name.strip().lower()] = value.strip()
    if headers.get("transfer-encoding", "").lower() == "chunked":
        body = await read_chunked(reader)
    else:
        try:
            n = int(headers.get("content-length", "0") or 0)
        except ValueError:
            raise ProtocolError("bad content-length") from None
        if n < 0 or n > MAX_BODY:
            raise ProtocolError(f"bad content-length {n}")
        body = await reader.readexactly(n)
    return Request(method, path, version, headers, body)


async def read_chunked(reader: asyncio.StreamReader) -> bytes:
    chunks: list[bytes] = []
    total = 0
    while True:
        size_line = await reader.readline()
        try:
            size = int(size_line.split(b";", 1)[0].strip() or b"0", 16)
        except ValueError:
            raise ProtocolError("bad chunk size") from None
        if size == 0:
            while (await reader.readline()) not in (b"\r\n", b"\n", b""):
                pass  # trailers
            return b"".join(chunks)
        total += size
        if total > MAX_BODY:
            raise ProtocolError("chunked body too large")
        chunks.append(await reader.readexactly(size))
        await reader.readexactly(2)


async def write_response(
    writer: asyncio.StreamWriter,
    status: int,
    body: bytes,
    headers: dict[str, str],
    close: bool = False,
) -> None:
    try:
        reason = HTTPStatus(status).phrase
    except ValueError:
        reason = "Unknown"
    head = [
        f"HTTP/1.1 {status} {reason}",
        "Content-Type: application/json; charset=utf-8",
        f"Content-Length: {len(body)}",
        "Connection: close" if close else "Connection: keep-alive",
        *(f"{k}: {v}" for k, v in headers.items()),
    ]
    writer.write(("\r\n".join(head) + "\r\n\r\n").encode("latin-1") + body)
    await writer.drain()
