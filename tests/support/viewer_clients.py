"""Browser tabs without a browser: WebSocket clients of the real review server on 127.0.0.1.

Each `ViewerClient` connects the way viser's page does (its subprotocol, the server's own
Origin, the camera message a page sends first), then reads and discards everything it is
sent, so the server does all the work a tab costs it. `connect_views` opens several and
waits for the app to have built each one's `ClientView`.
"""

from __future__ import annotations

import asyncio
import threading
from typing import TYPE_CHECKING

import msgspec
import viser
import websockets.asyncio.client as ws_client
from websockets.exceptions import ConnectionClosed

from tests.support.review_episodes import CAMERA_MESSAGE

if TYPE_CHECKING:
    from viewer.app import ClientView, ReviewApp


class ViewerClient:
    """One WebSocket client on a background loop that reads and discards all it is sent."""

    def __init__(self, port: int) -> None:
        self.port = port
        self.received = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=lambda: asyncio.run(self._run()), daemon=True)
        self._thread.start()

    async def _run(self) -> None:
        url = f"ws://127.0.0.1:{self.port}"
        async with ws_client.connect(
            url,
            origin=f"http://127.0.0.1:{self.port}",  # type: ignore[arg-type]
            subprotocols=[f"viser-v{viser.__version__}"],  # type: ignore[list-item]
            max_size=None,
        ) as c:
            await c.send(msgspec.msgpack.encode(CAMERA_MESSAGE))
            while not self._stop.is_set():
                try:
                    msg = await asyncio.wait_for(c.recv(), 0.2)
                    self.received += len(msg)
                except TimeoutError:
                    continue
                except ConnectionClosed:  # the server stopped first
                    return

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5)


def connect_views(
    app: ReviewApp, port: int, n: int, timeout_s: float = 600.0
) -> tuple[list[ViewerClient], list[ClientView]]:
    """Connect `n` clients at once; returns them and their views, in the order the views
    were ready. Waits on the app's view callback itself (`timeout_s` is only a ceiling)."""
    ready: list[ClientView] = []
    cond = threading.Condition()
    previous = app.on_view

    def on_view(view: ClientView) -> None:
        with cond:
            ready.append(view)
            cond.notify_all()
        if previous is not None:
            previous(view)

    app.on_view = on_view
    clients = [ViewerClient(port) for _ in range(n)]
    with cond:
        if not cond.wait_for(lambda: len(ready) >= n, timeout_s):
            raise TimeoutError(f"{len(ready)} of {n} review tabs connected in {timeout_s:.0f} s")
    app.on_view = previous
    return clients, list(ready)
