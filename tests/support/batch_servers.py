"""Fake batch APIs on 127.0.0.1 in the real shapes, for google-genai's and openai's clients.

- `FakeGeminiBatchServer`: `POST /{ver}/models/{model}:batchGenerateContent` with inline
  requests (`batch.inputConfig.requests.requests[]`, each `{request, metadata}`) creates a
  job, an operation `{name: "batches/ID", metadata: {state: BATCH_STATE_*, output: ...}}`;
  `GET /{ver}/batches/ID` polls it and, once ended, carries
  `output.inlinedResponses.inlinedResponses[]` (`{response, metadata}` or `{error}`);
  `GET /{ver}/batches` lists jobs (`operations`).
- `FakeOpenAIBatchServer`: `POST /v1/files` (multipart, purpose "batch", a JSONL of
  `{custom_id, method, url, body}` lines), `POST /v1/batches`, `GET /v1/batches/ID`
  (status validating -> in_progress -> completed | failed, `output_file_id`,
  `error_file_id`, `request_counts`), `GET /v1/files/ID/content`.

A job ends after `polls_to_end` status reads, unless `hold` is set (it stays running, to
kill a client while it polls). `outcome(i)` decides the fate of the i-th request received
over all jobs: "ok", "error" (an error entry) or "missing" (no entry at all);
`fail_jobs` makes whole jobs end failed without results. Answers come from
`answer(texts, images)` ("NO" by default). Also `QuotaGeminiServer` / `QuotaOpenAIServer`:
the live fakes whose 429s say a per-day quota is used up, in each provider's body shape.
"""

from __future__ import annotations

import asyncio
import base64
import contextlib
import email.parser
import email.policy
import itertools
import json
import re
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, Self

from tests.support.http11 import read_request, wants_close, write_response
from tests.support.vlm_servers import FakeGeminiServer, FakeOpenAIServer

Outcome = Literal["ok", "error", "missing"]
AnswerFn = Callable[[list[str], list[bytes]], str]


def _no(texts: list[str], images: list[bytes]) -> str:
    return "NO"


def _json(obj: object) -> bytes:
    return json.dumps(obj, separators=(",", ":")).encode()


@dataclass
class Job:
    """One batch job as the fake keeps it."""

    id: str
    model: str
    #: (key/custom id, texts, images) per request, in order
    requests: list[tuple[str, list[str], list[bytes]]]
    #: global index of each request
    indices: list[int]
    failed: bool = False
    polls: int = 0
    created: float = field(default_factory=time.time)


class _BatchServer:
    """HTTP/1.1 keep-alive server in a daemon thread; subclasses route requests."""

    name = "fake-batch"
    url_suffix = ""

    def __init__(
        self,
        *,
        answer: AnswerFn | None = None,
        outcome: Callable[[int], Outcome] | None = None,
        polls_to_end: int = 1,
        fail_jobs: bool = False,
        max_lifetime_s: float = 300.0,
    ) -> None:
        self.answer = answer or _no
        self.outcome = outcome or (lambda i: "ok")
        self.polls_to_end = polls_to_end
        self.fail_jobs = fail_jobs
        #: While set, every job stays running whatever the polls.
        self.hold = threading.Event()
        self.max_lifetime_s = max_lifetime_s
        self.jobs: dict[str, Job] = {}
        self.status_reads = 0
        #: Every HTTP request answered (uploads, creates, polls, downloads).
        self.http_calls = 0
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._received = 0
        self.port = 0
        self._ready = threading.Event()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._stop: asyncio.Event | None = None
        self._thread: threading.Thread | None = None

    # -- lifecycle ------------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}{self.url_suffix}"

    def start(self) -> Self:
        self._thread = threading.Thread(target=self._run, name=self.name, daemon=True)
        self._thread.start()
        if not self._ready.wait(10.0):
            raise RuntimeError(f"{self.name} did not start")
        return self

    def stop(self) -> None:
        if self._loop is not None and self._stop is not None and not self._loop.is_closed():
            with contextlib.suppress(RuntimeError):
                self._loop.call_soon_threadsafe(self._stop.set)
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
        finally:
            loop.close()

    async def _main(self) -> None:
        self._stop = asyncio.Event()
        server = await asyncio.start_server(self._on_connection, "127.0.0.1", 0)
        self.port = server.sockets[0].getsockname()[1]
        self._ready.set()
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self._stop.wait(), self.max_lifetime_s)
        server.close()

    async def _on_connection(
        self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter
    ) -> None:
        try:
            while True:
                req = await read_request(reader)
                if req is None:
                    break
                path = req.path.split("?", 1)[0]
                with self._lock:
                    self.http_calls += 1
                    status, body = self.route(req.method, path, req.headers, req.body)
                await write_response(writer, status, body, {})
                if wants_close(req):
                    break
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            writer.close()

    # -- shared job logic ------------------------------------------------------------
    @property
    def requests_received(self) -> int:
        """Requests received in all jobs (what a provider bills)."""
        with self._lock:
            return self._received

    def _new_job(self, model: str, requests: list[tuple[str, list[str], list[bytes]]]) -> Job:
        job_id = f"job{next(self._ids)}"
        indices = list(range(self._received, self._received + len(requests)))
        self._received += len(requests)
        job = Job(job_id, model, requests, indices, failed=self.fail_jobs)
        self.jobs[job_id] = job
        return job

    def _poll(self, job: Job) -> bool:
        """Count a status read; True once the job has ended."""
        self.status_reads += 1
        job.polls += 1
        return not self.hold.is_set() and job.polls >= self.polls_to_end

    def route(
        self, method: str, path: str, headers: dict[str, str], body: bytes
    ) -> tuple[int, bytes]:
        raise NotImplementedError


# -- Gemini ---------------------------------------------------------------------------

_CREATE = re.compile(r"^/(v1beta|v1|v1alpha)/models/([^/:]+):batchGenerateContent$")
_GET = re.compile(r"^/(v1beta|v1|v1alpha)/batches/([^/:]+)$")
_LIST = re.compile(r"^/(v1beta|v1|v1alpha)/batches$")


class FakeGeminiBatchServer(_BatchServer):
    """The Gemini API's batch mode with inline requests.

    `echo_metadata=False` leaves each request's metadata out of its response.
    """

    name = "fake-gemini-batch"

    def __init__(self, *, echo_metadata: bool = True, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.echo_metadata = echo_metadata

    def route(
        self, method: str, path: str, headers: dict[str, str], body: bytes
    ) -> tuple[int, bytes]:
        if method == "POST" and (m := _CREATE.match(path)):
            try:
                items = json.loads(body)["batch"]["inputConfig"]["requests"]["requests"]
                requests = [self._parse(item) for item in items]
            except (KeyError, TypeError, ValueError) as e:
                return 400, self._error(400, f"bad batch request: {e}")
            return 200, _json(self._op(self._new_job(m.group(2), requests), ended=False))
        if method == "GET" and (m := _GET.match(path)):
            job = self.jobs.get(m.group(2))
            if job is None:
                return 404, self._error(404, f"batch {m.group(2)} not found")
            return 200, _json(self._op(job, ended=self._poll(job)))
        if method == "GET" and _LIST.match(path):
            ops = [self._op(j, ended=j.polls >= self.polls_to_end) for j in self.jobs.values()]
            return 200, _json({"operations": ops})
        return 404, self._error(404, f"no route {method} {path}")

    @staticmethod
    def _parse(item: dict[str, Any]) -> tuple[str, list[str], list[bytes]]:
        texts, images = [], []
        for content in item["request"]["contents"]:
            for part in content["parts"]:
                if "text" in part:
                    texts.append(part["text"])
                blob = part.get("inlineData") or part.get("inline_data")
                if blob is not None:
                    s = blob["data"].replace("-", "+").replace("_", "/")
                    images.append(base64.b64decode(s + "=" * (-len(s) % 4)))
        return str((item.get("metadata") or {}).get("key", "")), texts, images

    def _op(self, job: Job, ended: bool) -> dict[str, Any]:
        state = "BATCH_STATE_RUNNING"
        meta: dict[str, Any] = {
            "@type": "type.googleapis.com/google.ai.generativelanguage.v1main.GenerateContentBatch",
            "model": f"models/{job.model}",
            "displayName": f"bpp-{job.id}",
            "createTime": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime(job.created)),
        }
        if ended and job.failed:
            state = "BATCH_STATE_FAILED"
        elif ended:
            state = "BATCH_STATE_SUCCEEDED"
            out = []
            for (key, texts, images), i in zip(job.requests, job.indices, strict=True):
                fate = self.outcome(i)
                if fate == "missing":
                    continue
                if fate == "error":
                    out.append(
                        {"error": {"code": 13, "message": "internal"}, "metadata": {"key": key}}
                    )
                    continue
                text = self.answer(texts, images)
                usage = {"promptTokenCount": 258 * len(images), "candidatesTokenCount": 1}
                response = {
                    "candidates": [
                        {
                            "content": {"parts": [{"text": text}], "role": "model"},
                            "finishReason": "STOP",
                        }
                    ],
                    "usageMetadata": usage,
                }
                entry: dict[str, Any] = {"response": response}
                if self.echo_metadata:
                    entry["metadata"] = {"key": key}
                out.append(entry)
            meta["output"] = {"inlinedResponses": {"inlinedResponses": out}}
        meta["state"] = state
        return {"name": f"batches/{job.id}", "metadata": meta, "done": ended}

    @staticmethod
    def _error(status: int, message: str) -> bytes:
        return _json({"error": {"code": status, "message": message, "status": "NOT_FOUND"}})


# -- OpenAI-compatible ------------------------------------------------------------------


class FakeOpenAIBatchServer(_BatchServer):
    """`/v1/files` + `/v1/batches` as OpenAI (and vLLM's batch runner) serve them."""

    name = "fake-openai-batch"
    url_suffix = "/v1"

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self.files: dict[str, bytes] = {}
        self._job_meta: dict[str, dict[str, Any]] = {}

    def _file(self, content: bytes, purpose: str, name: str) -> dict[str, Any]:
        file_id = f"file-{next(self._ids)}"
        self.files[file_id] = content
        return {
            "id": file_id,
            "object": "file",
            "bytes": len(content),
            "created_at": int(time.time()),
            "filename": name,
            "purpose": purpose,
            "status": "processed",
        }

    def route(
        self, method: str, path: str, headers: dict[str, str], body: bytes
    ) -> tuple[int, bytes]:
        if method == "POST" and path == "/v1/files":
            fields = _multipart(headers.get("content-type", ""), body)
            if "file" not in fields or fields.get("purpose", (b"", ""))[0] != b"batch":
                return 400, self._error("a batch file upload needs purpose=batch and a file")
            content, filename = fields["file"]
            return 200, _json(self._file(content, "batch", filename))
        if method == "POST" and path == "/v1/batches":
            spec = json.loads(body)
            lines = self.files.get(spec.get("input_file_id", ""))
            if lines is None or spec.get("endpoint") != "/v1/chat/completions":
                return 400, self._error("unknown input_file_id or endpoint")
            requests = [self._parse(json.loads(line)) for line in lines.splitlines() if line]
            new = self._new_job("", requests)
            self._job_meta[new.id] = {
                "metadata": spec.get("metadata"),
                "window": spec.get("completion_window"),
                "input": spec["input_file_id"],
            }
            return 200, _json(self._batch(new, ended=False))
        if method == "GET" and (m := re.match(r"^/v1/batches/([^/]+)$", path)):
            job = self.jobs.get(m.group(1))
            if job is None:
                return 404, self._error(f"no batch {m.group(1)}")
            return 200, _json(self._batch(job, ended=self._poll(job)))
        if method == "GET" and (m := re.match(r"^/v1/files/([^/]+)/content$", path)):
            data = self.files.get(m.group(1))
            return (200, data) if data is not None else (404, self._error("no such file"))
        return 404, self._error(f"no route {method} {path}")

    @staticmethod
    def _parse(line: dict[str, Any]) -> tuple[str, list[str], list[bytes]]:
        texts, images = [], []
        if line.get("url") != "/v1/chat/completions" or line.get("method") != "POST":
            raise ValueError("each line must POST /v1/chat/completions")
        for message in line["body"]["messages"]:
            for part in message["content"]:
                if part["type"] == "text":
                    texts.append(part["text"])
                elif part["type"] == "image_url":
                    images.append(base64.b64decode(part["image_url"]["url"].split(",", 1)[1]))
        return str(line["custom_id"]), texts, images

    def _batch(self, job: Job, ended: bool) -> dict[str, Any]:
        meta = self._job_meta[job.id]
        out: dict[str, Any] = {
            "id": job.id,
            "object": "batch",
            "endpoint": "/v1/chat/completions",
            "input_file_id": meta["input"],
            "completion_window": meta["window"] or "24h",
            "created_at": int(job.created),
            "status": "in_progress",
            "metadata": meta["metadata"],
            "request_counts": {"total": len(job.requests), "completed": 0, "failed": 0},
        }
        if not ended:
            return out
        if job.failed:
            out["status"] = "failed"
            out["errors"] = {
                "object": "list",
                "data": [{"code": "server_error", "message": "failed"}],
            }
            return out
        if "output" not in meta:
            ok_lines, err_lines = [], []
            for (custom_id, texts, images), i in zip(job.requests, job.indices, strict=True):
                fate = self.outcome(i)
                if fate == "missing":
                    continue
                if fate == "error":
                    err_lines.append(
                        {
                            "id": f"req-{i}",
                            "custom_id": custom_id,
                            "response": {
                                "status_code": 500,
                                "body": {"error": {"message": "internal"}},
                            },
                            "error": None,
                        }
                    )
                    continue
                completion = {
                    "id": f"chatcmpl-{i}",
                    "object": "chat.completion",
                    "created": int(time.time()),
                    "model": "fake",
                    "choices": [
                        {
                            "index": 0,
                            "message": {"role": "assistant", "content": self.answer(texts, images)},
                            "finish_reason": "stop",
                        }
                    ],
                    "usage": {
                        "prompt_tokens": 258 * len(images),
                        "completion_tokens": 1,
                        "total_tokens": 0,
                    },
                }
                ok_lines.append(
                    {
                        "id": f"req-{i}",
                        "custom_id": custom_id,
                        "response": {"status_code": 200, "request_id": f"r{i}", "body": completion},
                        "error": None,
                    }
                )
            jsonl = [b"\n".join(_json(x) for x in lines) + b"\n" for lines in (ok_lines, err_lines)]
            meta["output"] = (
                self._file(jsonl[0], "batch_output", "out.jsonl")["id"] if ok_lines else None
            )
            meta["errors"] = (
                self._file(jsonl[1], "batch_output", "err.jsonl")["id"] if err_lines else None
            )
            meta["counts"] = (len(ok_lines), len(err_lines))
        out["status"] = "completed"
        out["output_file_id"] = meta["output"]
        out["error_file_id"] = meta["errors"]
        done, failed = meta["counts"]
        out["request_counts"] = {"total": len(job.requests), "completed": done, "failed": failed}
        return out

    @staticmethod
    def _error(message: str) -> bytes:
        return _json(
            {
                "error": {
                    "message": message,
                    "type": "invalid_request_error",
                    "param": None,
                    "code": None,
                }
            }
        )


def _multipart(content_type: str, body: bytes) -> dict[str, tuple[bytes, str]]:
    """Form fields of a multipart/form-data body: name -> (bytes, filename or "")."""
    head = f"Content-Type: {content_type}\r\n\r\n".encode()
    msg = email.parser.BytesParser(policy=email.policy.HTTP).parsebytes(head + body)
    fields: dict[str, tuple[bytes, str]] = {}
    for part in msg.iter_parts() if msg.is_multipart() else ():
        name = part.get_param("name", header="content-disposition")
        payload = part.get_payload(decode=True)
        if isinstance(name, str) and isinstance(payload, bytes):
            fields[name] = (payload, part.get_filename() or "")
    return fields


# -- live fakes whose 429s name a daily quota ---------------------------------------------


class QuotaGeminiServer(FakeGeminiServer):
    """generateContent whose 429s carry Gemini's QuotaFailure for a per-day quota."""

    def error_body(self, status: int, message: str, retry_delay: str | None = None) -> bytes:
        if status != 429:
            return super().error_body(status, message, retry_delay)
        return _json(
            {
                "error": {
                    "code": 429,
                    "message": "You exceeded your current quota, please check your plan and "
                    "billing details.",
                    "status": "RESOURCE_EXHAUSTED",
                    "details": [
                        {
                            "@type": "type.googleapis.com/google.rpc.QuotaFailure",
                            "violations": [
                                {
                                    "quotaMetric": "generativelanguage.googleapis.com/"
                                    "generate_content_requests",
                                    "quotaId": "GenerateRequestsPerDayPerProjectPerModel",
                                    "quotaValue": "10000",
                                }
                            ],
                        },
                        {"@type": "type.googleapis.com/google.rpc.RetryInfo", "retryDelay": "1s"},
                    ],
                }
            }
        )


class QuotaOpenAIServer(FakeOpenAIServer):
    """chat.completions whose 429s say `insufficient_quota`, as OpenAI's do."""

    def error_body(self, status: int, message: str, retry_delay: str | None = None) -> bytes:
        if status != 429:
            return super().error_body(status, message, retry_delay)
        return _json(
            {
                "error": {
                    "message": "You exceeded your current quota, please check your plan and "
                    "billing details.",
                    "type": "insufficient_quota",
                    "param": None,
                    "code": "insufficient_quota",
                }
            }
        )
