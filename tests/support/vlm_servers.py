"""Fake Gemini and OpenAI-compatible VLM servers: real HTTP/1.1 on 127.0.0.1.

Each server runs an asyncio loop in a daemon thread, listens on a free port, keeps
connections alive, sets TCP_NODELAY on every accepted socket and answers the REST shape its
real counterpart uses, so the real SDKs can be driven against it:

- `FakeGeminiServer`: `POST /{v1,v1beta,v1alpha}/models/{model}:generateContent` (what
  google-genai's `client.aio.models.generate_content` sends with
  `HttpOptions(base_url=server.url)`; SDK 3.9 uses v1 unless GOOGLE_GENAI_API_VERSION says
  otherwise), answering `candidates[0].content.parts[0].text` and `usageMetadata`.
- `FakeOpenAIServer`: `POST /v1/chat/completions` (`AsyncOpenAI(base_url=server.url)`),
  answering `choices[0].message.content` and `usage`.

Behaviour per request comes from a fault script (`faults`: a list consumed in arrival order,
then "ok", or a callable `(index, request) -> Fault | None`), the answer text from `answer`
(a callable `ReceivedRequest -> str`; by default "YES" when `YES_MARKER` appears in a text
part, else "NO"), and every request waits `latency_s` seconds first. Counters (requests,
connections, in flight, max in flight, arrival times) and the decoded images received are
kept for assertions. Servers are context managers, stop themselves after `max_lifetime_s`
and never keep the interpreter alive.

    with FakeGeminiServer(latency_s=0.05, faults=[Fault.http(429, retry_after="2")]) as srv:
        client = genai.Client(api_key="k", http_options=types.HttpOptions(base_url=srv.url))
"""

from __future__ import annotations

import asyncio
import base64
import binascii
import collections
import contextlib
import dataclasses
import email.utils
import json
import re
import socket
import struct
import threading
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar, Self

from tests.support.faults import (
    GARBAGE_TEXT,
    YES_MARKER,
    AnswerFn,
    Fault,
    FaultKind,
    FaultScript,
    ReceivedRequest,
    default_answer,
    storm,
)
from tests.support.http11 import (
    STREAM_LIMIT,
    ProtocolError,
    Request,
    client_nodelay,
    read_request,
    wants_close,
    write_response,
)

__all__ = [
    "GARBAGE_TEXT",
    "TOKENS_PER_IMAGE",
    "YES_MARKER",
    "AnswerFn",
    "FakeGeminiServer",
    "FakeOpenAIServer",
    "FakeVlmServer",
    "Fault",
    "FaultKind",
    "FaultScript",
    "ReceivedRequest",
    "client_nodelay",
    "default_answer",
    "storm",
]

#: Prompt tokens the fakes charge per image (Gemini's figure for a <=384 px image).
TOKENS_PER_IMAGE = 258


class BadRequest(Exception):
    """The request body does not have the shape this server expects (answered with 400)."""


@dataclass
class _Counters:
    requests: int = 0
    connections: int = 0
    in_flight: int = 0
    max_in_flight: int = 0
    images: int = 0
    nodelay: list[bool] = field(default_factory=list)
    arrivals: list[float] = field(default_factory=list)


class FakeVlmServer:
    """Common HTTP/1.1 machinery; subclasses give the route and the JSON shapes."""

    #: Prefix the SDK's base URL needs ("" for gemini, "/v1" for openai).
    url_suffix: ClassVar[str] = ""
    name: ClassVar[str] = "fake"

    def __init__(
        self,
        *,
        answer: AnswerFn | None = None,
        latency_s: float = 0.0,
        faults: FaultScript | None = None,
        api_key: str | None = None,
        record_images: bool = True,
        max_records: int = 2000,
        max_lifetime_s: float = 600.0,
        hang_max_s: float = 60.0,
    ) -> None:
        """api_key: when set, requests without it (in the provider's header) get 401.

        record_images: keep decoded images and bodies of the last `max_records` requests
        (turn off for long benchmarks). max_lifetime_s: the server stops itself after this.
        hang_max_s: longest a "hang" holds a connection when the client never gives up.
        """
        self.answer: AnswerFn = answer or default_answer
        self.latency_s = latency_s
        self.api_key = api_key
        self.record_images = record_images
        self.max_lifetime_s = max_lifetime_s
        self.hang_max_s = hang_max_s
        self._lock = threading.Lock()
        self._records: collections.deque[ReceivedRequest] = collections.deque(maxlen=max_records)
        self._c = _Counters()
        self._faults: FaultScript | None = None
        self._fault_base = 0
        self.set_faults(faults)
        self.port = 0
        self._thread: threading.Thread | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._ready = threading.Event()
        self._start_error: BaseException | None = None
        self._tasks: set[asyncio.Task[None]] = set()
        self._writers: set[asyncio.StreamWriter] = set()
        self._gate_n = 0
        self._gate_timeout_s = 0.0
        self._gate_open: asyncio.Event | None = None

    # -- lifecycle ---------------------------------------------------------------------

    @property
    def url(self) -> str:
        """Base URL to give the SDK."""
        return f"http://127.0.0.1:{self.port}{self.url_suffix}"

    @property
    def running(self) -> bool:
        """Whether the server thread is alive (False before start, after stop or lifetime)."""
        return self._thread is not None and self._thread.is_alive()

    def start(self) -> Self:
        if self._thread is not None:
            raise RuntimeError("server already started")
        self._thread = threading.Thread(target=self._run, name=f"{self.name}-server", daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0):
            raise RuntimeError(f"{self.name} server did not start within 10 s")
        if self._start_error is not None:
            raise RuntimeError(f"{self.name} server failed to start") from self._start_error
        return self

    def stop(self) -> None:
        loop, stop = self._loop, self._stop
        if loop is not None and stop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):  # loop already finished
                loop.call_soon_threadsafe(stop.set)
        if self._thread is not None:
            self._thread.join(10.0)

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        loop = asyncio.new_event_loop()
        self._loop = loop
        try:
            loop.run_until_complete(self._main())
        except BaseException as e:  # reported by start() if it happens before ready
            self._start_error = e
            self._ready.set()
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        server = await asyncio.start_server(
            self._on_connection, "127.0.0.1", 0, backlog=4096, limit=STREAM_LIMIT
        )
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        try:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), self.max_lifetime_s)
        finally:
            server.close()
            for w in list(self._writers):
                w.transport.abort()
            for t in list(self._tasks):
                t.cancel()
            await asyncio.gather(*self._tasks, return_exceptions=True)
            await server.wait_closed()

    # -- configuration and counters (thread-safe) -------------------------------------

    def set_faults(self, faults: FaultScript | None) -> None:
        """Replace the fault script; a list starts again from the next request."""
        with self._lock:
            self._faults = faults
            self._fault_base = self._c.requests

    def set_gate(self, n: int, timeout_s: float = 10.0) -> None:
        """Hold every answer until `n` requests are in flight at once (or `timeout_s` passed).

        Proves concurrency without timing: if the client never has `n` requests out, answers
        come late and `max_in_flight` stays below `n`. `n=0` removes the gate.
        """
        with self._lock:
            # A fresh Event binds to the server's loop on first use, so it may be made here.
            self._gate_open = asyncio.Event()
            self._gate_n, self._gate_timeout_s = n, timeout_s

    def reset_counters(self) -> None:
        with self._lock:
            base = self._c.requests - self._fault_base
            self._c = _Counters(in_flight=self._c.in_flight)
            self._fault_base = -base
            self._records.clear()

    @property
    def request_count(self) -> int:
        with self._lock:
            return self._c.requests

    @property
    def connection_count(self) -> int:
        with self._lock:
            return self._c.connections

    @property
    def in_flight(self) -> int:
        with self._lock:
            return self._c.in_flight

    @property
    def max_in_flight(self) -> int:
        with self._lock:
            return self._c.max_in_flight

    @property
    def image_count(self) -> int:
        """Images received over all requests (counted even when not recorded)."""
        with self._lock:
            return self._c.images

    @property
    def arrivals(self) -> list[float]:
        """Arrival time of every request, `time.monotonic()` s, in order."""
        with self._lock:
            return list(self._c.arrivals)

    @property
    def nodelay(self) -> list[bool]:
        """Whether TCP_NODELAY was in effect on each accepted connection."""
        with self._lock:
            return list(self._c.nodelay)

    @property
    def requests(self) -> list[ReceivedRequest]:
        """The last `max_records` requests, in arrival order."""
        with self._lock:
            return list(self._records)

    @property
    def images(self) -> list[bytes]:
        """Recorded images of all recorded requests, in order."""
        return [img for r in self.requests for img in r.images]

    # -- HTTP ---------------------------------------------------------------------------

    async def _on_connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter):
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        self._writers.add(writer)
        sock = writer.get_extra_info("socket")
        nodelay = False
        if sock is not None:
            with contextlib.suppress(OSError):
                # Nagle plus delayed ACKs add ~40 ms per request on loopback.
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
                nodelay = bool(sock.getsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY))
        with self._lock:
            self._c.connections += 1
            self._c.nodelay.append(nodelay)
        try:
            while True:
                req = await read_request(reader)
                if req is None:
                    break
                keep_alive = await self._serve(req, reader, writer)
                if not keep_alive or wants_close(req):
                    break
        except (ConnectionError, asyncio.IncompleteReadError, asyncio.LimitOverrunError):
            pass
        except asyncio.CancelledError:
            # Only stop() cancels; ending normally keeps asyncio's stream callback from
            # logging the cancellation as an error.
            pass
        except ProtocolError as e:
            with contextlib.suppress(ConnectionError):
                await write_response(writer, 400, _json_bytes({"error": str(e)}), {}, close=True)
        finally:
            self._writers.discard(writer)
            writer.close()
            self._tasks.discard(task)

    async def _serve(
        self, http: Request, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> bool:
        t = time.monotonic()
        with self._lock:
            index = self._c.requests
            self._c.requests += 1
            self._c.arrivals.append(t)
            self._c.in_flight += 1
            self._c.max_in_flight = max(self._c.max_in_flight, self._c.in_flight)
            gate = self._gate_open if 0 < self._gate_n <= self._c.in_flight else None
        if gate is not None:
            gate.set()
        try:
            return await self._serve_counted(index, t, http, reader, writer)
        finally:
            with self._lock:
                self._c.in_flight -= 1

    async def _serve_counted(
        self,
        index: int,
        t: float,
        http: Request,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
    ) -> bool:
        model = self.route(http.method, http.path.split("?", 1)[0])
        if model is None:
            await write_response(writer, 404, self.error_body(404, f"no route {http.path}"), {})
            return True
        if self.api_key is not None and not self.key_matches(http.headers):
            await write_response(writer, 401, self.error_body(401, "API key not valid."), {})
            return True
        try:
            body = json.loads(http.body)
            if not isinstance(body, dict):
                raise BadRequest("body is not a JSON object")
            model, texts, images = self.parse(model, body)
        except (ValueError, BadRequest, KeyError, TypeError, binascii.Error) as e:
            await write_response(writer, 400, self.error_body(400, f"bad request: {e}"), {})
            return True
        n_text_tokens = sum(len(x.split()) for x in texts)
        draft = ReceivedRequest(
            index=index,
            t=t,
            method=http.method,
            path=http.path,
            headers=http.headers,
            model=model,
            texts=tuple(texts),
            images=tuple(images),
            n_images=len(images),
            body=body,
            fault=Fault.ok(),
            answer=None,
            tokens_in=n_text_tokens + TOKENS_PER_IMAGE * len(images),
            tokens_out=0,
        )
        fault = self._fault_for(index, draft)
        answer: str | None = None
        if fault.kind in ("ok", "garbage"):
            answer = fault.text if fault.text is not None else self.answer(draft)
        record = dataclasses.replace(
            draft,
            fault=fault,
            answer=answer,
            tokens_out=max(1, len(answer.split())) if answer is not None else 0,
            images=draft.images if self.record_images else (),
            body=body if self.record_images else None,
        )
        with self._lock:
            self._records.append(record)
            self._c.images += record.n_images
        del draft, body, images

        if fault.kind == "hang":
            await self._hang(reader)
            return False
        with self._lock:
            gate = self._gate_open if self._gate_n > 0 else None
            gate_timeout = self._gate_timeout_s
        if gate is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(gate.wait(), gate_timeout)
        if self.latency_s > 0:
            assert self._stop is not None
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._stop.wait(), self.latency_s)
        if fault.kind == "reset":
            sock = writer.get_extra_info("socket")
            if sock is not None:
                # SO_LINGER 0: close() sends RST instead of FIN.
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
            writer.transport.abort()
            return False
        if fault.kind == "status":
            headers = dict(fault.headers)
            if fault.retry_after is not None:
                headers["Retry-After"] = fault.retry_after
            elif fault.retry_after_date_in_s is not None:
                when = time.time() + fault.retry_after_date_in_s
                headers["Retry-After"] = email.utils.formatdate(when, usegmt=True)
            payload = self.error_body(fault.status, "fault injected", fault.retry_delay)
            await write_response(writer, fault.status, payload, headers)
            return True
        if fault.kind == "invalid_json":
            await write_response(writer, 200, self.ok_body(record, "YES")[:-7], {})
            return True
        if fault.kind == "empty":
            await write_response(writer, 200, self.empty_body(record), {})
            return True
        assert answer is not None
        await write_response(writer, 200, self.ok_body(record, answer), {})
        return True

    def _fault_for(self, index: int, request: ReceivedRequest) -> Fault:
        with self._lock:
            script, base = self._faults, self._fault_base
        if script is None:
            return Fault.ok()
        if callable(script):
            return script(index, request) or Fault.ok()
        i = index - base
        return script[i] if 0 <= i < len(script) else Fault.ok()

    async def _hang(self, reader: asyncio.StreamReader) -> None:
        """Hold the connection until the client closes it, the server stops, or hang_max_s."""
        assert self._stop is not None
        eof = asyncio.ensure_future(reader.read(1 << 16))
        stop = asyncio.ensure_future(self._stop.wait())
        try:
            await asyncio.wait({eof, stop}, timeout=self.hang_max_s, return_when="FIRST_COMPLETED")
        finally:
            for f in (eof, stop):
                f.cancel()
            await asyncio.gather(eof, stop, return_exceptions=True)

    # -- provider shapes (subclasses) ----------------------------------------------------

    def route(self, method: str, path: str) -> str | None:
        """The model named by a known route, "" when the body names it, None for 404."""
        raise NotImplementedError

    def key_matches(self, headers: dict[str, str]) -> bool:
        raise NotImplementedError

    def parse(self, model: str, body: dict[str, Any]) -> tuple[str, list[str], list[bytes]]:
        """(model, text parts, decoded images) of a request body; raises BadRequest."""
        raise NotImplementedError

    def ok_body(self, req: ReceivedRequest, answer: str) -> bytes:
        raise NotImplementedError

    def empty_body(self, req: ReceivedRequest) -> bytes:
        raise NotImplementedError

    def error_body(self, status: int, message: str, retry_delay: str | None = None) -> bytes:
        raise NotImplementedError


# -- Gemini ------------------------------------------------------------------------------

_GEMINI_ROUTE = re.compile(r"^/(v1beta|v1|v1alpha)/models/([^/:]+):generateContent$")
_GRPC_STATUS = {
    400: "INVALID_ARGUMENT",
    401: "UNAUTHENTICATED",
    403: "PERMISSION_DENIED",
    404: "NOT_FOUND",
    408: "DEADLINE_EXCEEDED",
    409: "ABORTED",
    413: "INVALID_ARGUMENT",
    422: "INVALID_ARGUMENT",
    429: "RESOURCE_EXHAUSTED",
    500: "INTERNAL",
    501: "UNIMPLEMENTED",
    502: "UNAVAILABLE",
    503: "UNAVAILABLE",
    504: "DEADLINE_EXCEEDED",
}


class FakeGeminiServer(FakeVlmServer):
    """The Gemini API's generateContent endpoint (API-key auth in `x-goog-api-key`)."""

    url_suffix = ""
    name = "fake-gemini"

    def route(self, method: str, path: str) -> str | None:
        m = _GEMINI_ROUTE.match(path)
        return m.group(2) if method == "POST" and m else None

    def key_matches(self, headers: dict[str, str]) -> bool:
        return headers.get("x-goog-api-key") == self.api_key

    def parse(self, model: str, body: dict[str, Any]) -> tuple[str, list[str], list[bytes]]:
        texts: list[str] = []
        images: list[bytes] = []
        contents = body["contents"]
        if not isinstance(contents, list) or not contents:
            raise BadRequest("contents must be a non-empty list")
        for content in contents:
            for part in content["parts"]:
                if "text" in part:
                    texts.append(str(part["text"]))
                blob = part.get("inlineData") or part.get("inline_data")
                if blob is not None:
                    if blob.get("mimeType", blob.get("mime_type")) != "image/jpeg":
                        raise BadRequest("only image/jpeg inline data is expected")
                    images.append(_b64decode(blob["data"]))
        return model, texts, images

    def _usage(self, req: ReceivedRequest, out: int) -> dict[str, int]:
        return {
            "promptTokenCount": req.tokens_in,
            "candidatesTokenCount": out,
            "totalTokenCount": req.tokens_in + out,
        }

    def ok_body(self, req: ReceivedRequest, answer: str) -> bytes:
        return _json_bytes(
            {
                "candidates": [
                    {
                        "content": {"parts": [{"text": answer}], "role": "model"},
                        "finishReason": "STOP",
                        "index": 0,
                    }
                ],
                "usageMetadata": self._usage(req, req.tokens_out),
                "modelVersion": req.model,
                "responseId": f"fake-{req.index}",
            }
        )

    def empty_body(self, req: ReceivedRequest) -> bytes:
        return _json_bytes(
            {"candidates": [], "usageMetadata": self._usage(req, 0), "modelVersion": req.model}
        )

    def error_body(self, status: int, message: str, retry_delay: str | None = None) -> bytes:
        error: dict[str, Any] = {
            "code": status,
            "message": message,
            "status": _GRPC_STATUS.get(status, "UNKNOWN"),
        }
        if retry_delay is not None:
            error["details"] = [
                {"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": retry_delay}
            ]
        return _json_bytes({"error": error})


# -- OpenAI-compatible ---------------------------------------------------------------------

_DATA_URL = re.compile(r"^data:(image/[a-z0-9.+-]+);base64,(.*)$", re.DOTALL)


class FakeOpenAIServer(FakeVlmServer):
    """An OpenAI-compatible chat completions endpoint (vLLM / Ollama / llama.cpp style)."""

    url_suffix = "/v1"
    name = "fake-openai"

    def route(self, method: str, path: str) -> str | None:
        return "" if method == "POST" and path == "/v1/chat/completions" else None

    def key_matches(self, headers: dict[str, str]) -> bool:
        return headers.get("authorization") == f"Bearer {self.api_key}"

    def parse(self, model: str, body: dict[str, Any]) -> tuple[str, list[str], list[bytes]]:
        texts: list[str] = []
        images: list[bytes] = []
        messages = body["messages"]
        if not isinstance(messages, list) or not messages:
            raise BadRequest("messages must be a non-empty list")
        for message in messages:
            content = message["content"]
            if isinstance(content, str):
                texts.append(content)
                continue
            for part in content:
                if part["type"] == "text":
                    texts.append(str(part["text"]))
                elif part["type"] == "image_url":
                    m = _DATA_URL.match(part["image_url"]["url"])
                    if m is None or m.group(1) != "image/jpeg":
                        raise BadRequest("image_url must be a data:image/jpeg;base64 URL")
                    images.append(_b64decode(m.group(2)))
                else:
                    raise BadRequest(f"unknown content part type {part['type']!r}")
        return str(body["model"]), texts, images

    def _envelope(self, req: ReceivedRequest, choices: list[Any], out: int) -> bytes:
        return _json_bytes(
            {
                "id": f"chatcmpl-fake-{req.index}",
                "object": "chat.completion",
                "created": int(time.time()),
                "model": req.model,
                "choices": choices,
                "usage": {
                    "prompt_tokens": req.tokens_in,
                    "completion_tokens": out,
                    "total_tokens": req.tokens_in + out,
                },
            }
        )

    def ok_body(self, req: ReceivedRequest, answer: str) -> bytes:
        choice = {
            "index": 0,
            "message": {"role": "assistant", "content": answer},
            "finish_reason": "stop",
        }
        return self._envelope(req, [choice], req.tokens_out)

    def empty_body(self, req: ReceivedRequest) -> bytes:
        return self._envelope(req, [], 0)

    def error_body(self, status: int, message: str, retry_delay: str | None = None) -> bytes:
        kind = {401: "authentication_error", 403: "permission_error", 429: "rate_limit_error"}
        return _json_bytes(
            {
                "error": {
                    "message": message,
                    "type": kind.get(
                        status, "invalid_request_error" if status < 500 else "server_error"
                    ),
                    "param": None,
                    "code": None,
                }
            }
        )


# -- helpers ------------------------------------------------------------------------------


def _json_bytes(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


def _b64decode(data: object) -> bytes:
    """Standard or URL-safe base64 (google-genai sends URL-safe), padding optional."""
    if not isinstance(data, str):
        raise BadRequest("base64 data must be a string")
    s = data.strip().replace("-", "+").replace("_", "/")
    return base64.b64decode(s + "=" * (-len(s) % 4), validate=True)
