"""The fake VLM servers themselves, driven by plain HTTP clients over 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import contextlib
import http.client
import json
import socket
import time
from collections.abc import Iterator
from typing import Any

import pytest

from tests.support.vlm_servers import (
    GARBAGE_TEXT,
    YES_MARKER,
    FakeGeminiServer,
    FakeOpenAIServer,
    FakeVlmServer,
    Fault,
    ReceivedRequest,
    storm,
)

GEMINI_PATH = "/v1beta/models/gemini-test:generateContent"
OPENAI_PATH = "/v1/chat/completions"
JPEG = b"\xff\xd8\xff\xe0fake-jpeg-bytes\xff\xd9"


def gemini_body(text: str = "Is it open?", images: tuple[bytes, ...] = (JPEG,)) -> dict[str, Any]:
    parts: list[dict[str, Any]] = [
        {"inlineData": {"mimeType": "image/jpeg", "data": base64.urlsafe_b64encode(i).decode()}}
        for i in images
    ]
    return {"contents": [{"role": "user", "parts": [*parts, {"text": text}]}]}


def openai_body(text: str = "Is it open?", images: tuple[bytes, ...] = (JPEG,)) -> dict[str, Any]:
    content: list[dict[str, Any]] = [
        {
            "type": "image_url",
            "image_url": {"url": "data:image/jpeg;base64," + base64.b64encode(i).decode()},
        }
        for i in images
    ]
    content.append({"type": "text", "text": text})
    return {"model": "m", "messages": [{"role": "user", "content": content}]}


def post(
    conn: http.client.HTTPConnection, path: str, body: object, headers: dict[str, str] | None = None
) -> tuple[int, dict[str, str], bytes]:
    data = body if isinstance(body, bytes) else json.dumps(body).encode()
    conn.request(
        "POST", path, body=data, headers={"Content-Type": "application/json", **(headers or {})}
    )
    resp = conn.getresponse()
    return resp.status, {k.lower(): v for k, v in resp.getheaders()}, resp.read()


_opened: list[http.client.HTTPConnection] = []


@pytest.fixture(autouse=True)
def _close_connections() -> Iterator[None]:
    yield
    while _opened:
        _opened.pop().close()


def connect(srv: FakeVlmServer) -> http.client.HTTPConnection:
    """A client connection to `srv`, closed after the test."""
    conn = http.client.HTTPConnection("127.0.0.1", srv.port, timeout=10)
    _opened.append(conn)
    return conn


def gemini_text(payload: bytes) -> str:
    return str(json.loads(payload)["candidates"][0]["content"]["parts"][0]["text"])


def wait_until(cond: Any, limit_s: float = 10.0) -> bool:
    deadline = time.monotonic() + limit_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.01)
    return bool(cond())


def test_gemini_answers_by_marker_over_one_keep_alive_connection() -> None:
    with FakeGeminiServer() as srv:
        conn = connect(srv)
        s1, _, yes = post(conn, GEMINI_PATH, gemini_body(f"open? {YES_MARKER}"))
        s2, _, no = post(conn, GEMINI_PATH, gemini_body("open?"))
        conn.close()
        assert (s1, s2) == (200, 200)
        assert (gemini_text(yes), gemini_text(no)) == ("YES", "NO")
        usage = json.loads(yes)["usageMetadata"]
        assert usage["totalTokenCount"] == usage["promptTokenCount"] + usage["candidatesTokenCount"]
        assert srv.request_count == 2 and srv.connection_count == 1
        assert srv.nodelay == [True]
        assert srv.images == [JPEG, JPEG] and srv.image_count == 2
        assert srv.requests[0].model == "gemini-test"


def test_openai_answers_with_choices_and_usage() -> None:
    with FakeOpenAIServer() as srv:
        status, _, payload = post(
            connect(srv), OPENAI_PATH, openai_body(f"{YES_MARKER}", (JPEG, b"2"))
        )
        reply = json.loads(payload)
        assert status == 200
        assert reply["choices"][0]["message"]["content"] == "YES"
        assert reply["usage"]["prompt_tokens"] == srv.requests[0].tokens_in
        assert srv.images == [JPEG, b"2"]


def test_fault_list_is_played_in_order_then_ok() -> None:
    faults = [Fault.http(429, retry_after="3"), Fault.http(503), Fault.garbage(), Fault.empty()]
    with FakeGeminiServer(faults=faults) as srv:
        conn = connect(srv)
        got = [post(conn, GEMINI_PATH, gemini_body()) for _ in range(5)]
        assert [g[0] for g in got] == [429, 503, 200, 200, 200]
        assert got[0][1]["retry-after"] == "3" and "retry-after" not in got[1][1]
        assert json.loads(got[0][2])["error"]["status"] == "RESOURCE_EXHAUSTED"
        assert gemini_text(got[2][2]) == GARBAGE_TEXT
        assert json.loads(got[3][2])["candidates"] == []
        assert gemini_text(got[4][2]) == "NO"
        srv.set_faults([Fault.http(500)])  # a new list starts from the next request
        assert post(conn, GEMINI_PATH, gemini_body())[0] == 500


def test_callable_fault_script_and_answer_see_the_request() -> None:
    seen: list[int] = []

    def script(index: int, req: ReceivedRequest) -> Fault | None:
        seen.append(index)
        return Fault.http(400) if "bad" in req.prompt else None

    def answer(req: ReceivedRequest) -> str:
        return f"{req.n_images} images"

    with FakeOpenAIServer(faults=script, answer=answer) as srv:
        conn = connect(srv)
        assert post(conn, OPENAI_PATH, openai_body("bad one"))[0] == 400
        _, _, payload = post(conn, OPENAI_PATH, openai_body("good", (JPEG, JPEG, JPEG)))
        assert json.loads(payload)["choices"][0]["message"]["content"] == "3 images"
        assert seen == [0, 1]


def test_invalid_json_fault_sends_a_truncated_body() -> None:
    with FakeOpenAIServer(faults=[Fault.invalid_json()]) as srv:
        status, _, payload = post(connect(srv), OPENAI_PATH, openai_body())
        assert status == 200
        with pytest.raises(json.JSONDecodeError):
            json.loads(payload)


def test_gemini_retry_info_and_extra_headers() -> None:
    fault = Fault.http(429, retry_delay="17s", headers={"retry-after-ms": "250"})
    with FakeGeminiServer(faults=[fault]) as srv:
        status, headers, payload = post(connect(srv), GEMINI_PATH, gemini_body())
    (detail,) = json.loads(payload)["error"]["details"]
    assert status == 429 and detail["retryDelay"] == "17s" and headers["retry-after-ms"] == "250"


def test_reset_fault_resets_the_connection() -> None:
    with FakeGeminiServer(faults=[Fault.reset()]) as srv:
        conn = connect(srv)
        with pytest.raises((ConnectionResetError, http.client.RemoteDisconnected)):
            post(conn, GEMINI_PATH, gemini_body())
        assert srv.request_count == 1


def test_hang_holds_until_the_client_leaves() -> None:
    with FakeOpenAIServer(faults=[Fault.hang()]) as srv:
        sock = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        data = json.dumps(openai_body()).encode()
        head = f"POST {OPENAI_PATH} HTTP/1.1\r\nHost: x\r\nContent-Length: {len(data)}\r\n\r\n"
        sock.sendall(head.encode() + data)
        assert wait_until(lambda: srv.in_flight == 1)
        sock.settimeout(0.3)
        with pytest.raises(TimeoutError):
            sock.recv(1)  # nothing is answered
        sock.close()
        assert wait_until(lambda: srv.in_flight == 0)
        assert srv.request_count == 1


def test_errors_for_unknown_route_bad_body_and_wrong_key() -> None:
    with FakeGeminiServer(api_key="k1") as srv:
        conn = connect(srv)
        good = {"x-goog-api-key": "k1"}
        assert post(conn, "/v1beta/models/m:countTokens", gemini_body(), good)[0] == 404
        assert post(conn, GEMINI_PATH, b"{not json", good)[0] == 400
        assert post(conn, GEMINI_PATH, {"contents": []}, good)[0] == 400
        assert post(conn, GEMINI_PATH, gemini_body(), {"x-goog-api-key": "k2"})[0] == 401
        assert post(conn, GEMINI_PATH, gemini_body(), good)[0] == 200


def test_chunked_request_body_is_read() -> None:
    with FakeOpenAIServer() as srv:
        data = json.dumps(openai_body(YES_MARKER)).encode()
        chunks = [data[:10], data[10:]]
        conn = connect(srv)
        conn.putrequest("POST", OPENAI_PATH)
        conn.putheader("Transfer-Encoding", "chunked")
        conn.endheaders()
        for c in chunks:
            conn.send(f"{len(c):x}\r\n".encode() + c + b"\r\n")
        conn.send(b"0\r\n\r\n")
        resp = conn.getresponse()
        assert json.loads(resp.read())["choices"][0]["message"]["content"] == "YES"


def test_not_recording_images_keeps_counts_only() -> None:
    with FakeGeminiServer(record_images=False) as srv:
        post(connect(srv), GEMINI_PATH, gemini_body(images=(JPEG, JPEG)))
        (req,) = srv.requests
        assert req.images == () and req.body is None and req.n_images == 2
        assert srv.image_count == 2


def test_latency_delays_each_answer() -> None:
    with FakeOpenAIServer(latency_s=0.2) as srv:
        conn = connect(srv)
        t0 = time.monotonic()
        post(conn, OPENAI_PATH, openai_body())
        post(conn, OPENAI_PATH, openai_body())
        # lower bounds only (asyncio timers may fire up to a clock tick early)
        assert time.monotonic() - t0 >= 0.39
        a, b = srv.arrivals
        assert b - a >= 0.19


def test_300_keep_alive_connections_in_flight_at_once() -> None:
    n = 300
    data = json.dumps(gemini_body(YES_MARKER)).encode()
    head = f"POST {GEMINI_PATH} HTTP/1.1\r\nHost: x\r\nContent-Length: {len(data)}\r\n\r\n".encode()

    async def one(port: int) -> list[str]:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
        texts = []
        for _ in range(2):  # the second request reuses the connection
            writer.write(head + data)
            status_line = await reader.readline()
            assert status_line.startswith(b"HTTP/1.1 200")
            length = 0
            while (line := await reader.readline()) != b"\r\n":
                if line.lower().startswith(b"content-length:"):
                    length = int(line.split(b":")[1])
            texts.append(gemini_text(await reader.readexactly(length)))
        writer.close()
        return texts

    async def run(port: int) -> list[list[str]]:
        return await asyncio.gather(*(one(port) for _ in range(n)))

    with FakeGeminiServer(record_images=False) as srv:
        srv.set_gate(n)
        results = asyncio.run(run(srv.port))
        assert results == [["YES", "YES"]] * n
        assert srv.max_in_flight == n
        assert srv.connection_count == n and srv.request_count == 2 * n
        assert all(srv.nodelay)


def test_server_stops_itself_and_on_exit_even_while_hanging() -> None:
    srv = FakeGeminiServer(max_lifetime_s=0.2).start()
    assert wait_until(lambda: not srv.running)
    with pytest.raises(OSError):
        socket.create_connection(("127.0.0.1", srv.port), timeout=2)

    with FakeGeminiServer(faults=[Fault.hang()], hang_max_s=60) as srv2:
        sock = socket.create_connection(("127.0.0.1", srv2.port), timeout=10)
        data = json.dumps(gemini_body()).encode()
        sock.sendall(
            f"POST {GEMINI_PATH} HTTP/1.1\r\nContent-Length: {len(data)}\r\n\r\n".encode() + data
        )
        assert wait_until(lambda: srv2.in_flight == 1)
    assert not srv2.running  # stop() did not wait for the hang
    with contextlib.suppress(ConnectionResetError):  # dropped with a reset: as good
        assert sock.recv(1) == b""  # the connection was dropped
    sock.close()


def test_reset_counters_keeps_script_position() -> None:
    with FakeOpenAIServer(faults=[Fault.http(500), Fault.http(502)]) as srv:
        conn = connect(srv)
        assert post(conn, OPENAI_PATH, openai_body())[0] == 500
        srv.reset_counters()
        assert srv.request_count == 0 and srv.requests == []
        assert post(conn, OPENAI_PATH, openai_body())[0] == 502
        assert post(conn, OPENAI_PATH, openai_body())[0] == 200
        assert srv.request_count == 2


def test_storm_plays_its_fault_until_it_ends() -> None:
    with FakeOpenAIServer() as srv:
        conn = connect(srv)
        srv.set_faults(storm(Fault.http(429, retry_after="1"), 1.0))
        first = post(conn, OPENAI_PATH, openai_body())
        assert first[0] == 429 and first[1]["retry-after"] == "1"
        assert wait_until(lambda: post(conn, OPENAI_PATH, openai_body())[0] == 200)


@pytest.mark.parametrize(
    "raw",
    [b"NONSENSE\r\n\r\n", b"POST /v1/chat/completions HTTP/1.1\r\nContent-Length: x\r\n\r\n"],
    ids=["request-line", "content-length"],
)
def test_malformed_http_gets_400_and_close(raw: bytes) -> None:
    with FakeOpenAIServer() as srv:
        sock = socket.create_connection(("127.0.0.1", srv.port), timeout=10)
        sock.sendall(raw)
        reply = b""
        while chunk := sock.recv(4096):
            reply += chunk
        sock.close()
        assert reply.startswith(b"HTTP/1.1 400") and b"Connection: close" in reply
        assert srv.running  # the server carries on
