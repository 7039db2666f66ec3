"""Exposure: bind-host policy, Origin/Host checks on the handshake, no share URL,
hostile client messages."""

from __future__ import annotations

import asyncio
import socket
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import msgspec
import pytest
import viser
import websockets.asyncio.client as ws_client
from websockets.exceptions import InvalidStatus

from data_schemas.tasks import get_task
from tests.support.review_episodes import CAMERA_MESSAGE, TASK
from viewer.app import ReviewApp
from viewer.catalog import Catalog
from viewer.security import OriginPolicy, bind_warning, is_loopback, start_server

SUBPROTOCOL = f"viser-v{viser.__version__}"


@pytest.fixture
def served(episodes: Path) -> Iterator[tuple[ReviewApp, Any, int]]:
    server, stats = start_server("127.0.0.1", 0)
    app = ReviewApp(server, Catalog([episodes], TASK), get_task(TASK))
    try:
        yield app, stats, server.get_port()
    finally:
        app.stop()
        server.stop()


async def _handshake(port: int, origin: str | None, host: str | None = None) -> str:
    headers = {"Host": host} if host else None
    try:
        async with ws_client.connect(
            f"ws://127.0.0.1:{port}",
            origin=origin,  # type: ignore[arg-type]
            additional_headers=headers,
            subprotocols=[SUBPROTOCOL],
            open_timeout=10,
        ):
            return "open"
    except InvalidStatus as e:
        return str(e.response.status_code)


def test_bind_policy():
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4")
    assert bind_warning("127.0.0.1") is None
    warning = bind_warning("0.0.0.0")
    assert warning is not None and "0.0.0.0" in warning


def test_foreign_origins_are_refused_at_the_handshake(served):
    _app, stats, port = served
    own = f"http://127.0.0.1:{port}"
    cases = {
        own: "open",
        "http://evil.example": "403",
        f"http://evil.example:{port}": "403",
        f"http://localhost:{port + 1}": "403",
        f"https://127.0.0.1:{port}.evil.example": "403",
        "null": "403",
        None: "403",  # no Origin header at all
    }
    for origin, want in cases.items():
        assert asyncio.run(_handshake(port, origin)) == want, origin
    # DNS rebinding: the attacker's name resolves to 127.0.0.1, Host and Origin agree.
    rebound = f"evil.example:{port}"
    assert asyncio.run(_handshake(port, f"http://{rebound}", host=rebound)) == "403"
    assert stats.refused == 7


def test_share_url_requests_are_refused_and_nothing_connects_out(served, monkeypatch):
    app, stats, port = served
    outbound: list[Any] = []
    real_connect = socket.socket.connect

    def watch(self: socket.socket, address: Any) -> Any:
        host = address[0] if isinstance(address, tuple) else address
        if not (isinstance(host, str) and is_loopback(host)):
            outbound.append(address)
        return real_connect(self, address)

    monkeypatch.setattr(socket.socket, "connect", watch)

    async def ask() -> None:
        async with ws_client.connect(
            f"ws://127.0.0.1:{port}",
            origin=f"http://127.0.0.1:{port}",  # type: ignore[arg-type]
            subprotocols=[SUBPROTOCOL],
        ) as c:
            await c.send(msgspec.msgpack.encode({"type": "ShareUrlRequest"}))
            await asyncio.sleep(0.5)

    asyncio.run(ask())
    assert app.server.request_share_url() is None
    assert stats.share_requests_refused == 2
    assert app.server._share_tunnel is None
    assert outbound == []


HOSTILE_VALUES = [
    "../outside/evil.mcap",
    "/etc/passwd",
    "..%2F..%2Fetc%2Fpasswd",
    "ep_a.mcap\x00",
    "A" * 4096,
    "ep_b.mcap",
    "ep_b.mcap · unreviewed",
    "ep_a.mcap/../../x",
    "\\..\\x",
    "file:///etc/passwd",
]


def test_hostile_dropdown_values_select_nothing(served):
    app, stats, port = served

    async def send_all(seen: list[str]) -> None:
        async with ws_client.connect(
            f"ws://127.0.0.1:{port}",
            origin=f"http://127.0.0.1:{port}",  # type: ignore[arg-type]
            subprotocols=[SUBPROTOCOL],
            max_size=None,
        ) as c:
            await c.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
            for _ in range(200):
                if app.views:
                    break
                await asyncio.sleep(0.05)
            view = next(iter(app.views.values()))
            uuid = view.dropdown._impl.uuid
            slider = view.slider._impl.uuid
            for value in HOSTILE_VALUES:
                await c.send(
                    msgspec.msgpack.encode(
                        {"type": "GuiUpdateMessage", "uuid": uuid, "updates": {"value": value}}
                    )
                )
            for value in (float("nan"), float("inf"), -1e300):
                await c.send(
                    msgspec.msgpack.encode(
                        {"type": "GuiUpdateMessage", "uuid": slider, "updates": {"value": value}}
                    )
                )
            await asyncio.sleep(1.5)
            entry = view.session.entry
            seen.append(entry.key if entry else "")

    seen: list[str] = []
    asyncio.run(send_all(seen))
    # Every hostile value was looked up and rejected; the tab kept showing ep_a.
    assert seen == ["ep_a.mcap"]
    assert stats.refused == 0


def test_origin_policy_for_wildcard_binds_requires_same_origin():
    policy = OriginPolicy.for_bind("0.0.0.0", ["robot-pc"])
    from websockets.datastructures import Headers

    ok = Headers(
        {"Host": "robot-pc:8080", "Upgrade": "websocket", "Origin": "http://robot-pc:8080"}
    )
    assert policy.refusal(ok, 8080) is None
    bad = Headers(
        {"Host": "robot-pc:8080", "Upgrade": "websocket", "Origin": "http://evil.example:8080"}
    )
    assert policy.refusal(bad, 8080) is not None
    assert policy.refusal(ok, 9090) is not None  # not the port it arrived on


def test_wildcard_and_lan_binds_still_require_a_host_naming_this_server():
    import socket

    from websockets.datastructures import Headers

    def host_ok(policy: OriginPolicy, host: str) -> bool:
        return policy.refusal(Headers({"Host": f"{host}:8080"}), 8080) is None

    for bind in ("0.0.0.0", "::"):
        policy = OriginPolicy.for_bind(bind)
        assert not host_ok(policy, "evil.example")  # DNS rebinding
        assert not host_ok(policy, "203.0.113.7")  # an address that is not this machine's
        assert host_ok(policy, "127.0.0.1") and host_ok(policy, "localhost")
        assert host_ok(policy, socket.gethostname())
        assert host_ok(OriginPolicy.for_bind(bind, ["Robot-PC.lab"]), "robot-pc.lab")
    lan = OriginPolicy.for_bind("192.0.2.10")
    assert host_ok(lan, "192.0.2.10") and host_ok(lan, socket.gethostname())
    assert not host_ok(lan, "evil.example") and not host_ok(lan, "127.0.0.1")
