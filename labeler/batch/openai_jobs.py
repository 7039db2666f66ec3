"""OpenAI-compatible batches through the openai SDK: a JSONL file, `/v1/batches`, results.

Each line is `{"custom_id": cache key, "method": "POST", "url": "/v1/chat/completions",
"body": ...}` with the live backend's messages and settings; the file is uploaded with
purpose "batch", the job created with a 24 h completion window, and the output (and error)
files are downloaded when it ends. Statuses: validating/in_progress/finalizing/cancelling
-> running; completed -> succeeded; expired and cancelled with an output file ->
succeeded (partial results are used), else failed; failed -> failed.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from labeler.batch.base import JobStatus, last_polled, provider_http_client
from labeler.errors import BatchApiError, RunStopped
from labeler.vlm.base import VlmReply, VlmRequest
from labeler.vlm.http_errors import one_line, origin
from labeler.vlm.openai_compat import KEY_HINT, MAX_TOKENS, NO_KEY, TEMPERATURE, OpenAIBackend

if TYPE_CHECKING:
    from labeler.vlm.base import BackendConfig, VlmBackend

ENDPOINT = "/v1/chat/completions"
_RUNNING = {"validating", "in_progress", "finalizing", "cancelling"}


class OpenAIBatch:
    name = "openai"

    def __init__(self, backend: VlmBackend, cfg: BackendConfig) -> None:
        from openai import OpenAI

        self._model = backend.model
        self._key = cfg.api_key or None
        self._http = provider_http_client()
        self._client = OpenAI(
            base_url=cfg.base_url,
            api_key=self._key or NO_KEY,
            max_retries=2,
            http_client=self._http,
        )
        self._where = origin(str(self._client.base_url))
        self._jobs: dict[str, Any] = {}

    def _call(self, what: str, fn: Any, *args: Any, **kwargs: Any) -> Any:
        import openai

        try:
            return fn(*args, **kwargs)
        except openai.APIStatusError as e:
            code = int(e.status_code)
            if code in (401, 403):
                raise RunStopped(f"openai: HTTP {code} from {self._where}; {KEY_HINT}") from None
            raise BatchApiError(
                f"openai batch {what}: HTTP {code}: {one_line(str(e.message), self._key)}"
            ) from None
        except openai.OpenAIError as e:
            raise BatchApiError(
                f"openai batch {what}: {type(e).__name__} talking to {self._where}"
            ) from None

    def submit(self, requests: Sequence[tuple[str, VlmRequest]], label: str) -> str:
        lines = []
        for key, request in requests:
            body = {
                "model": self._model,
                "messages": OpenAIBackend.messages(request),
                "temperature": TEMPERATURE,
                "max_tokens": MAX_TOKENS,
            }
            line = {"custom_id": key, "method": "POST", "url": ENDPOINT, "body": body}
            lines.append(json.dumps(line, separators=(",", ":")))
        data = ("\n".join(lines) + "\n").encode()
        upload = self._call(
            "upload",
            self._client.files.create,
            file=(f"{label}.jsonl", data, "application/jsonl"),
            purpose="batch",
        )
        job = self._call(
            "create",
            self._client.batches.create,
            input_file_id=upload.id,
            endpoint=ENDPOINT,
            completion_window="24h",
            metadata={"bpp": label},
        )
        return str(job.id)

    def poll(self, job_id: str) -> JobStatus:
        job = self._call("retrieve", self._client.batches.retrieve, job_id)
        self._jobs[job_id] = job
        status = str(job.status)
        if status == "completed" or (status in ("expired", "cancelled") and job.output_file_id):
            return JobStatus("succeeded", status)
        if status in _RUNNING:
            return JobStatus("running", status)
        errors = getattr(getattr(job, "errors", None), "data", None) or []
        detail = "; ".join(one_line(str(e.message or e.code), self._key, 80) for e in errors[:3])
        return JobStatus("failed", status, detail)

    def _lines(self, file_id: str | None) -> list[dict[str, Any]]:
        if not file_id:
            return []
        text = self._call("download", self._client.files.content, file_id).text
        out = []
        for raw in text.splitlines():
            if raw.strip():
                try:
                    out.append(json.loads(raw))
                except ValueError:
                    continue  # a damaged line: that request is asked again next run
        return out

    def results(self, job_id: str, keys: Sequence[str]) -> dict[str, VlmReply | str]:
        job = last_polled(self._jobs, job_id, self.poll)
        out: dict[str, VlmReply | str] = {}
        for line in self._lines(job.error_file_id) + self._lines(job.output_file_id):
            key = line.get("custom_id")
            if not isinstance(key, str):
                continue
            response = line.get("response") or {}
            body = response.get("body") or {}
            if line.get("error") or response.get("status_code") != 200:
                err = line.get("error") or body.get("error") or {}
                message = err.get("message") if isinstance(err, dict) else str(err)
                status = response.get("status_code", "?")
                out[key] = f"openai batch: HTTP {status}: {one_line(str(message), self._key)}"
                continue
            try:
                text = body["choices"][0]["message"]["content"] or ""
            except (KeyError, IndexError, TypeError):
                out[key] = "openai batch: response without choices"
                continue
            usage = body.get("usage") or {}
            out[key] = VlmReply(
                str(text),
                int(usage.get("prompt_tokens") or 0),
                int(usage.get("completion_tokens") or 0),
            )
        return out

    def close(self) -> None:
        self._client.close()
        self._http.close()
