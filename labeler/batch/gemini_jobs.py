"""Gemini Batch through google-genai: `client.batches.create` with inline requests.

Each request is an `InlinedRequest` with the live backend's contents and generation
settings and `metadata={"key": cache key}`; results come back in
`job.dest.inlined_responses` (the same order, each with its metadata, or an error); a
response without the metadata is placed by its position when none is missing.
Inline jobs are limited to ~20 MB of requests by the API, which `labeler.batch.flow`
respects by cutting jobs; an uploaded JSONL file (the API's other source) is not used.
Job states: QUEUED/PENDING/RUNNING/UPDATING/PAUSED -> running; SUCCEEDED and
PARTIALLY_SUCCEEDED -> succeeded; FAILED/CANCELLED/EXPIRED -> failed.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

from labeler.batch.base import BuildsContents, JobStatus, last_polled, provider_http_client
from labeler.errors import BatchApiError, RunStopped
from labeler.vlm.base import VlmReply, VlmRequest
from labeler.vlm.gemini import KEY_HINT, MAX_OUTPUT_TOKENS, TEMPERATURE
from labeler.vlm.http_errors import one_line, origin

if TYPE_CHECKING:
    from labeler.vlm.base import BackendConfig, VlmBackend

_SUCCEEDED = {"JOB_STATE_SUCCEEDED", "JOB_STATE_PARTIALLY_SUCCEEDED"}
_FAILED = {"JOB_STATE_FAILED", "JOB_STATE_CANCELLED", "JOB_STATE_EXPIRED"}


class GeminiBatch:
    name = "gemini"

    def __init__(self, backend: VlmBackend, cfg: BackendConfig) -> None:
        from google import genai
        from google.genai import types

        if not cfg.api_key:
            raise BatchApiError(
                "gemini: no API key; export GEMINI_API_KEY (or GOOGLE_API_KEY) and run again"
            )
        self._backend = backend
        self._types = types
        self._key = cfg.api_key
        self._where = origin(cfg.base_url) if cfg.base_url else "the Gemini API"
        self._http = provider_http_client()
        self._client = genai.Client(
            vertexai=False,
            api_key=cfg.api_key,
            http_options=types.HttpOptions(
                base_url=cfg.base_url,
                retry_options=types.HttpRetryOptions(attempts=3),
                httpx_client=self._http,
            ),
        )
        self._jobs: dict[str, Any] = {}

    def _call(self, what: str, fn: Any, **kwargs: Any) -> Any:
        from google.genai import errors

        try:
            return fn(**kwargs)
        except errors.APIError as e:
            code = int(e.code or 0)
            if code in (401, 403):
                raise RunStopped(f"gemini: HTTP {code} from {self._where}; {KEY_HINT}") from None
            detail = one_line(" ".join(str(x) for x in (e.status, e.message) if x), self._key)
            raise BatchApiError(f"gemini batch {what}: HTTP {code}: {detail}") from None
        except Exception as e:  # transport errors: the job is kept and polled again later
            raise BatchApiError(
                f"gemini batch {what}: {type(e).__name__} talking to {self._where}: "
                f"{one_line(str(e), self._key, 80)}"
            ) from None

    def submit(self, requests: Sequence[tuple[str, VlmRequest]], label: str) -> str:
        t = self._types
        backend = self._backend
        if not isinstance(backend, BuildsContents):
            raise BatchApiError("gemini batch: the backend cannot build Gemini contents")
        config = t.GenerateContentConfig(
            temperature=TEMPERATURE, max_output_tokens=MAX_OUTPUT_TOKENS
        )
        inline = [
            t.InlinedRequest(
                model=self._backend.model,
                contents=backend.contents(request),
                metadata={"key": key},
                config=config,
            )
            for key, request in requests
        ]
        job = self._call(
            "create",
            self._client.batches.create,
            model=self._backend.model,
            src=inline,
            config=t.CreateBatchJobConfig(display_name=label),
        )
        if not job.name:
            raise BatchApiError(f"gemini batch create: {self._where} returned no job name")
        return str(job.name)

    def poll(self, job_id: str) -> JobStatus:
        job = self._call("get", self._client.batches.get, name=job_id)
        self._jobs[job_id] = job
        state = job.state.name if job.state is not None else "JOB_STATE_UNSPECIFIED"
        if state in _SUCCEEDED:
            return JobStatus("succeeded", state)
        if state in _FAILED:
            detail = one_line(str(job.error.message or ""), self._key) if job.error else ""
            return JobStatus("failed", state, detail)
        return JobStatus("running", state)

    def results(self, job_id: str, keys: Sequence[str]) -> dict[str, VlmReply | str]:
        job = last_polled(self._jobs, job_id, self.poll)
        out: dict[str, VlmReply | str] = {}
        responses = (job.dest.inlined_responses if job.dest is not None else None) or []
        # Responses come in request order; the key in each one's metadata is preferred, and
        # the order is trusted only when every request has a response.
        by_order = len(responses) == len(keys)
        for i, item in enumerate(responses):
            key = (item.metadata or {}).get("key") or (keys[i] if by_order else None)
            if not key:
                continue  # an answer that cannot be placed is asked again next run
            if item.error is not None or item.response is None:
                message = item.error.message if item.error is not None else "no response"
                out[key] = f"gemini batch: {one_line(str(message), self._key)}"
                continue
            response = item.response
            if not response.candidates:
                out[key] = "gemini batch: response without candidates"
                continue
            usage = response.usage_metadata
            tokens_in = (usage.prompt_token_count or 0) if usage else 0
            tokens_out = (
                (usage.candidates_token_count or 0) + (usage.thoughts_token_count or 0)
                if usage
                else 0
            )
            out[key] = VlmReply(response.text or "", tokens_in, tokens_out)
        return out

    def close(self) -> None:
        self._client.close()
        self._http.close()
