"""GeminiBackend through the real google-genai SDK against FakeGeminiServer on 127.0.0.1."""

from __future__ import annotations

import asyncio
import gc
import logging
import time
from collections.abc import Callable, Iterator
from typing import Any

import pytest

from labeler.errors import BackendConfigError
from labeler.vlm.base import AuthError, BackendConfig, RetryableError, VlmReply, VlmRequest
from labeler.vlm.gemini import DEFAULT_MODEL, GeminiBackend
from tests.support.fault_matrix import MATRIX, Case
from tests.support.vlm_requests import sample_request
from tests.support.vlm_servers import FakeGeminiServer, Fault, client_nodelay

KEY = "AIzaCANARY-gemini-0123456789"


@pytest.fixture
def server() -> Iterator[FakeGeminiServer]:
    with FakeGeminiServer(api_key=KEY) as srv:
        yield srv


def ask_all(
    srv: FakeGeminiServer, requests: list[VlmRequest], timeout_s: float = 10.0, model: str = ""
) -> list[VlmReply | BaseException]:
    """Ask each request concurrently through one backend; replies or raised errors."""

    async def run() -> list[Any]:
        backend = GeminiBackend(BackendConfig(model=model, base_url=srv.url, api_key=KEY))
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


def ask(srv: FakeGeminiServer, request: VlmRequest, timeout_s: float = 10.0) -> VlmReply:
    (out,) = ask_all(srv, [request], timeout_s)
    if isinstance(out, BaseException):
        raise out
    return out


def test_yes_and_no_answers(server: FakeGeminiServer) -> None:
    yes, no = ask_all(server, [sample_request(yes=True, seed=1), sample_request(seed=2)])
    assert isinstance(yes, VlmReply) and yes.text == "YES"
    assert isinstance(no, VlmReply) and no.text == "NO"


def test_images_arrive_byte_identical_after_their_captions(server: FakeGeminiServer) -> None:
    request = sample_request(seed=3, strict=True)
    ask(server, request)
    (got,) = server.requests
    assert got.images == tuple(img.jpeg for img in request.images)
    # caption, image, caption, image, ..., prompt last
    assert got.texts == (*(img.caption for img in request.images), request.text)
    parts = got.body["contents"][0]["parts"] if got.body else []
    kinds = ["text" if "text" in p else "image" for p in parts]
    assert kinds == ["text", "image"] * len(request.images) + ["text"]
    assert got.body and got.body["generationConfig"]["temperature"] == 0


def test_default_model_key_in_header_not_url(server: FakeGeminiServer) -> None:
    ask(server, sample_request())
    (got,) = server.requests
    assert got.model == DEFAULT_MODEL
    assert got.headers["x-goog-api-key"] == KEY
    assert KEY not in got.path
    assert got.headers["x-server-timeout"] == "10"  # our deadline, told to the server


def test_token_usage_is_parsed(server: FakeGeminiServer) -> None:
    reply = ask(server, sample_request(yes=True))
    (got,) = server.requests
    assert got.tokens_in > 4 * 258
    assert (reply.tokens_in, reply.tokens_out) == (got.tokens_in, got.tokens_out)


@pytest.mark.parametrize("case", MATRIX, ids=[c.id for c in MATRIX])
def test_fault_is_classified_after_exactly_one_request(
    server: FakeGeminiServer, case: Case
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
        assert "GEMINI_API_KEY" in message


def test_retry_info_delay_in_the_body_is_honoured(server: FakeGeminiServer) -> None:
    server.set_faults([Fault.http(429, retry_delay="17s")])
    (err,) = ask_all(server, [sample_request()])
    assert isinstance(err, RetryableError) and err.retry_after == 17.0


def test_hang_is_cut_at_the_timeout(server: FakeGeminiServer) -> None:
    server.set_faults([Fault.hang()])
    (err,) = ask_all(server, [sample_request()], timeout_s=0.5)
    assert isinstance(err, RetryableError)
    assert "within 0.5 s" in str(err)  # our deadline fired, not the server's hang limit
    assert server.request_count == 1
    assert wait_until(lambda: server.in_flight == 0)  # the client dropped the connection


def test_wrong_key_is_an_auth_error_without_the_key() -> None:
    with FakeGeminiServer(api_key="the-real-key") as srv:
        (err,) = ask_all(srv, [sample_request()])
    assert isinstance(err, AuthError)
    assert "GEMINI_API_KEY" in str(err) and KEY not in str(err)


def test_refused_connection_is_retryable() -> None:
    with FakeGeminiServer() as srv:
        pass  # stopped: its port now refuses connections
    (err,) = ask_all(srv, [sample_request()])
    assert isinstance(err, RetryableError) and err.status is None


def test_key_never_logged_at_debug(
    server: FakeGeminiServer, caplog: pytest.LogCaptureFixture
) -> None:
    server.set_faults([Fault.ok(), Fault.http(500), Fault.http(401)])
    with caplog.at_level(logging.DEBUG):
        ask_all(server, [sample_request(seed=s) for s in range(3)])
    assert "HTTP Request" in caplog.text  # httpx2's INFO line was captured
    assert KEY not in caplog.text


def test_64_asks_in_flight_at_once(server: FakeGeminiServer) -> None:
    server.set_gate(64)
    requests = [sample_request(yes=i % 2 == 0, seed=i) for i in range(64)]
    replies = ask_all(server, requests)
    assert [getattr(r, "text", r) for r in replies] == ["YES", "NO"] * 32
    assert server.request_count == 64
    assert server.max_in_flight == 64
    assert all(server.nodelay)


def test_params_and_missing_key() -> None:
    backend = GeminiBackend(BackendConfig(model="gemini-3-pro", api_key=KEY))
    assert backend.model == "gemini-3-pro" and backend.cacheable and backend.name == "gemini"
    assert backend.params()["temperature"] == "0"
    assert all(isinstance(v, str) for v in backend.params().values())
    asyncio.run(backend.aclose())
    with pytest.raises(BackendConfigError, match="GEMINI_API_KEY"):
        GeminiBackend(BackendConfig(api_key=None))


def test_client_sockets_have_tcp_nodelay(server: FakeGeminiServer) -> None:
    async def run() -> list[bool]:
        backend = GeminiBackend(BackendConfig(model="", base_url=server.url, api_key=KEY))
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
def test_one_backend_serves_successive_event_loops(server: FakeGeminiServer) -> None:
    backend = GeminiBackend(BackendConfig(model="", base_url=server.url, api_key=KEY))
    first = asyncio.run(backend.ask(sample_request(yes=True), 10.0))
    second = asyncio.run(backend.ask(sample_request(), 10.0))  # pool of a closed loop
    asyncio.run(backend.aclose())
    del backend
    gc.collect()  # release the first loop's sockets here, under this test's filters
    assert (first.text, second.text) == ("YES", "NO")
    assert server.request_count == 2


def test_loopback_server_bypasses_an_environment_proxy(
    server: FakeGeminiServer, monkeypatch: pytest.MonkeyPatch
) -> None:
    for var in ("HTTP_PROXY", "http_proxy", "ALL_PROXY", "all_proxy"):
        monkeypatch.setenv(var, "http://127.0.0.9:9")  # nothing listens there
    monkeypatch.delenv("NO_PROXY", raising=False)
    monkeypatch.delenv("no_proxy", raising=False)
    (reply,) = ask_all(server, [sample_request(yes=True)])
    assert isinstance(reply, VlmReply) and reply.text == "YES"


@pytest.mark.parametrize(
    ("model", "effort", "thinking"),
    [
        ("gemini-3-flash-preview", "low", {"thinkingLevel": "LOW"}),
        ("gemini-3-pro-preview", "none", {"thinkingLevel": "MINIMAL"}),
        ("gemini-2.5-flash", "none", {"thinkingBudget": 0}),
        ("gemini-2.5-pro", "none", {"thinkingBudget": 128}),
    ],
)
def test_media_resolution_and_thinking_reach_the_server_and_the_cache_key(
    server: FakeGeminiServer, model: str, effort: str, thinking: dict[str, object]
) -> None:
    cfg = BackendConfig(
        model=model,
        base_url=server.url,
        api_key=KEY,
        media_resolution="low",
        reasoning_effort=effort,
    )

    async def run() -> dict[str, str]:
        backend = GeminiBackend(cfg)
        try:
            await backend.ask(sample_request(), 10.0)
            return backend.params()
        finally:
            await backend.aclose()

    params = asyncio.run(run())
    (got,) = server.requests
    assert got.body is not None
    gen = got.body["generationConfig"]
    assert gen["mediaResolution"] == "MEDIA_RESOLUTION_LOW"
    # The SDK spells these fields in snake_case (the API reads both spellings).
    sent = gen.get("thinkingConfig", gen.get("thinking_config"))
    assert {k.replace("_", "").lower(): v for k, v in sent.items()} == {
        k.lower(): v for k, v in thinking.items()
    }
    assert params["media_resolution"] == "low" and params["reasoning_effort"] == effort


def test_default_settings_send_neither_and_keep_the_old_cache_key(
    server: FakeGeminiServer,
) -> None:
    ask(server, sample_request())
    (got,) = server.requests
    assert got.body is not None
    assert "mediaResolution" not in got.body["generationConfig"]
    assert "thinkingConfig" not in got.body["generationConfig"]
    backend = GeminiBackend(BackendConfig(api_key=KEY, base_url=server.url))
    assert set(backend.params()) == {"temperature", "max_output_tokens"}
    asyncio.run(backend.aclose())
