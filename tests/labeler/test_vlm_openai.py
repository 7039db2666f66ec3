"""OpenAIBackend through the real openai SDK against FakeOpenAIServer on 127.0.0.1."""

from __future__ import annotations

import asyncio
import base64
import gc
import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from labeler.errors import BackendConfigError
from labeler.vlm.base import AuthError, BackendConfig, RetryableError, VlmReply, VlmRequest
from labeler.vlm.openai_compat import MAX_TOKENS, NO_KEY, OpenAIBackend
from tests.support.fault_matrix import MATRIX, Case
from tests.support.vlm_requests import sample_request
from tests.support.vlm_servers import FakeOpenAIServer, Fault, client_nodelay

KEY = "sk-CANARY-openai-0123456789"
MODEL = "qwen2.5-vl"


@pytest.fixture
def server() -> Iterator[FakeOpenAIServer]:
    with FakeOpenAIServer(api_key=KEY) as srv:
        yield srv


def ask_all(
    srv: FakeOpenAIServer,
    requests: list[VlmRequest],
    timeout_s: float = 10.0,
    key: str | None = KEY,
) -> list[VlmReply | BaseException]:
    """Ask each request concurrently through one backend; replies or raised errors."""

    async def run() -> list[Any]:
        backend = OpenAIBackend(BackendConfig(model=MODEL, base_url=srv.url, api_key=key))
        try:
            return await asyncio.gather(
                *(backend.ask(r, timeout_s) for r in requests), return_exceptions=True
            )
        finally:
            await backend.aclose()

    return asyncio.run(run())


def wait_until(cond: Callable[[], bool], limit_s: float = 10.0) -> bool:
    deadline = time.monotonic() + limit_s
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)
    return cond()


def ask(srv: FakeOpenAIServer, request: VlmRequest, timeout_s: float = 10.0) -> VlmReply:
    (out,) = ask_all(srv, [request], timeout_s)
    if isinstance(out, BaseException):
        raise out
    return out


def test_yes_and_no_answers(server: FakeOpenAIServer) -> None:
    yes, no = ask_all(server, [sample_request(yes=True, seed=1), sample_request(seed=2)])
    assert isinstance(yes, VlmReply) and yes.text == "YES"
    assert isinstance(no, VlmReply) and no.text == "NO"


def test_images_arrive_as_data_urls_after_their_captions(server: FakeOpenAIServer) -> None:
    request = sample_request(seed=3, strict=True)
    ask(server, request)
    (got,) = server.requests
    assert got.images == tuple(img.jpeg for img in request.images)
    assert got.texts == (*(img.caption for img in request.images), request.text)
    assert got.body is not None
    (message,) = got.body["messages"]
    assert message["role"] == "user"
    kinds = [p["type"] for p in message["content"]]
    assert kinds == ["text", "image_url"] * len(request.images) + ["text"]
    url = message["content"][1]["image_url"]["url"]
    assert url == "data:image/jpeg;base64," + base64.b64encode(request.images[0].jpeg).decode()
    assert got.model == MODEL
    assert got.body["temperature"] == 0 and got.body["max_tokens"] == MAX_TOKENS


def test_key_in_header_not_url(server: FakeOpenAIServer) -> None:
    ask(server, sample_request())
    (got,) = server.requests
    assert got.headers["authorization"] == f"Bearer {KEY}"
    assert KEY not in got.path


def test_no_key_sends_a_placeholder_local_servers_accept() -> None:
    with FakeOpenAIServer() as srv:
        (reply,) = ask_all(srv, [sample_request(yes=True)], key=None)
        (got,) = srv.requests
    assert isinstance(reply, VlmReply) and reply.text == "YES"
    assert got.headers["authorization"] == f"Bearer {NO_KEY}"


def test_token_usage_is_parsed(server: FakeOpenAIServer) -> None:
    reply = ask(server, sample_request(yes=True))
    (got,) = server.requests
    assert got.tokens_in > 4 * 258
    assert (reply.tokens_in, reply.tokens_out) == (got.tokens_in, got.tokens_out)


@pytest.mark.parametrize("case", MATRIX, ids=[c.id for c in MATRIX])
def test_fault_is_classified_after_exactly_one_request(
    server: FakeOpenAIServer, case: Case
) -> None:
    server.set_faults([case.fault])
    (err,) = ask_all(server, [sample_request()])
    assert type(err) is case.error, err
    assert server.request_count == 1  # no SDK-level retry
    assert isinstance(err, Exception)
    message = str(err)
    assert "\n" not in message and KEY not in message
    if isinstance(err, RetryableError):
        assert err.status == case.status
        if case.retry_after is None:
            assert err.retry_after is None
        else:
            assert err.retry_after == pytest.approx(case.retry_after, abs=5)
    if isinstance(err, AuthError):
        assert "OPENAI_API_KEY" in message


def test_retry_after_ms_header_is_preferred(server: FakeOpenAIServer) -> None:
    # OpenAI's own servers send retry-after-ms next to Retry-After.
    server.set_faults([Fault.http(429, retry_after="9", headers={"retry-after-ms": "1500"})])
    (err,) = ask_all(server, [sample_request()])
    assert isinstance(err, RetryableError) and err.retry_after == 1.5


def test_hang_is_cut_at_the_timeout(server: FakeOpenAIServer) -> None:
    server.set_faults([Fault.hang()])
    (err,) = ask_all(server, [sample_request()], timeout_s=0.5)
    assert isinstance(err, RetryableError)
    assert "within 0.5 s" in str(err)  # our deadline fired, not the server's hang limit
    assert server.request_count == 1
    assert wait_until(lambda: server.in_flight == 0)  # the client dropped the connection


def test_wrong_key_is_an_auth_error_without_the_key() -> None:
    with FakeOpenAIServer(api_key="the-real-key") as srv:
        (err,) = ask_all(srv, [sample_request()])
    assert isinstance(err, AuthError)
    assert "OPENAI_API_KEY" in str(err) and KEY not in str(err)
    assert srv.request_count == 1


def test_refused_connection_is_retryable() -> None:
    with FakeOpenAIServer() as srv:
        pass  # stopped: its port now refuses connections
    (err,) = ask_all(srv, [sample_request()])
    assert isinstance(err, RetryableError) and err.status is None


def test_key_never_logged_at_debug(
    server: FakeOpenAIServer, caplog: pytest.LogCaptureFixture
) -> None:
    server.set_faults([Fault.ok(), Fault.http(500), Fault.http(401)])
    with caplog.at_level(logging.DEBUG):
        ask_all(server, [sample_request(seed=s) for s in range(3)])
    assert "HTTP Request" in caplog.text  # httpx2's INFO line was captured
    assert KEY not in caplog.text


def test_64_asks_in_flight_at_once(server: FakeOpenAIServer) -> None:
    server.set_gate(64)
    requests = [sample_request(yes=i % 2 == 0, seed=i) for i in range(64)]
    replies = ask_all(server, requests)
    assert [getattr(r, "text", r) for r in replies] == ["YES", "NO"] * 32
    assert server.request_count == 64
    assert server.max_in_flight == 64
    assert all(server.nodelay)


def test_params_and_missing_model() -> None:
    backend = OpenAIBackend(BackendConfig(model=MODEL, base_url="http://127.0.0.1:9/v1"))
    assert backend.model == MODEL and backend.cacheable and backend.name == "openai"
    assert backend.params() == {"temperature": "0", "max_tokens": str(MAX_TOKENS)}
    asyncio.run(backend.aclose())
    with pytest.raises(BackendConfigError, match="--model"):
        OpenAIBackend(BackendConfig(model=""))


def test_client_sockets_have_tcp_nodelay(server: FakeOpenAIServer) -> None:
    async def run() -> list[bool]:
        backend = OpenAIBackend(BackendConfig(model=MODEL, base_url=server.url, api_key=KEY))
        await asyncio.gather(*(backend.ask(sample_request(seed=i), 10.0) for i in range(4)))
        flags = client_nodelay(server.port)  # the pool keeps the connections open
        await backend.aclose()
        return flags

    server.set_gate(4)  # four connections at once
    flags = asyncio.run(run())
    assert len(flags) == 4 and all(flags)


# The first loop's pooled sockets can only be released by the garbage collector.
@pytest.mark.filterwarnings("ignore::ResourceWarning")
@pytest.mark.filterwarnings("ignore::pytest.PytestUnraisableExceptionWarning")
def test_one_backend_serves_successive_event_loops(server: FakeOpenAIServer) -> None:
    backend = OpenAIBackend(BackendConfig(model=MODEL, base_url=server.url, api_key=KEY))
    first = asyncio.run(backend.ask(sample_request(yes=True), 10.0))
    second = asyncio.run(backend.ask(sample_request(), 10.0))  # pool of a closed loop
    asyncio.run(backend.aclose())
    del backend
    gc.collect()  # release the first loop's sockets here, under this test's filters
    assert (first.text, second.text) == ("YES", "NO")
    assert server.request_count == 2


def test_loopback_server_bypasses_an_environment_proxy(
    server: FakeOpenAIServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy"):
        monkeypatch.setenv(var, "http://127.0.0.9:9")  # nothing listens there
    monkeypatch.delenv("NO_PROXY", raising=False)
    monkeypatch.delenv("no_proxy", raising=False)
    (reply,) = ask_all(server, [sample_request(yes=True)])
    assert isinstance(reply, VlmReply) and reply.text == "YES"


def test_detail_and_reasoning_effort_reach_the_server_and_the_cache_key(
    server: FakeOpenAIServer,
) -> None:
    cfg = BackendConfig(
        model=MODEL,
        base_url=server.url,
        api_key=KEY,
        media_resolution="low",
        reasoning_effort="minimal",
    )

    async def run() -> dict[str, str]:
        backend = OpenAIBackend(cfg)
        try:
            await backend.ask(sample_request(), 10.0)
            return backend.params()
        finally:
            await backend.aclose()

    params = asyncio.run(run())
    (got,) = server.requests
    assert got.body is not None and got.body["reasoning_effort"] == "minimal"
    # A reasoning model refuses max_tokens and temperature 0: neither is sent.
    assert "max_tokens" not in got.body and "temperature" not in got.body
    parts = got.body["messages"][0]["content"]
    details = [p["image_url"]["detail"] for p in parts if p["type"] == "image_url"]
    assert details and set(details) == {"low"}
    assert params == {"detail": "low", "reasoning_effort": "minimal"}
    ask_all(server, [sample_request(seed=9)])  # defaults: neither is sent
    body = server.requests[-1].body
    assert body is not None and "reasoning_effort" not in body
    assert all("detail" not in p.get("image_url", {}) for p in body["messages"][0]["content"])
