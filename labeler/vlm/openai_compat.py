"""OpenAI-compatible backend: the openai SDK's `AsyncOpenAI` against any chat server.

Works with vLLM, SGLang, Ollama and llama.cpp (`--base-url http://host:port/v1`) as well as
OpenAI itself. Each query is one user message whose content parts are, in order: for every
image its caption text then the image as a `data:image/jpeg;base64,...` URL (the recorded
JPEG bytes), and the task prompt last.

One attempt per `ask` (`max_retries=0`); the key travels in the Authorization header, never
in a URL. `max_tokens` (not `max_completion_tokens`) is sent because every compatible
server reads it; OpenAI's own reasoning models refuse it and temperature 0 (HTTP 400,
RequestRejected), so use a chat model there.

Cost settings (both enter `params()`, so the cache key, and are sent only when set):
`--media-resolution` as each image's `detail` (low, auto for medium, high) and
`--reasoning-effort` as `reasoning_effort` (servers that do not reason ignore or refuse it).
A reasoning model thinks before it answers and refuses `max_tokens` and a temperature other
than its own, so with `--reasoning-effort` neither is sent (the answer is not capped).
"""

from __future__ import annotations

import asyncio
import base64
from typing import TYPE_CHECKING, Any

from labeler.errors import BackendConfigError
from labeler.vlm.base import RetryableError, VlmError, VlmReply, VlmRequest
from labeler.vlm.http_errors import (
    classify_status,
    new_session,
    one_line,
    origin,
    parse_retry_after,
    session_for_loop,
    transport_error,
)

if TYPE_CHECKING:
    import httpx2
    from openai import AsyncOpenAI
    from openai.types.chat import ChatCompletionContentPartParam, ChatCompletionMessageParam

    from data_schemas.episode import Episode
    from labeler.vlm.base import BackendConfig

TEMPERATURE = 0.0
#: Enough for "YES", "**NO**" or "Answer: YES." and a few words after it.
MAX_TOKENS = 16
#: Sent when no key is set: local servers ignore it, but the SDK requires one.
NO_KEY = "EMPTY"
#: `--media-resolution` as OpenAI's image `detail`.
DETAIL = {"low": "low", "medium": "auto", "high": "high"}
KEY_HINT = (
    "check OPENAI_API_KEY (for a local server without keys leave it unset; otherwise set "
    "the key the server expects)"
)


class OpenAIBackend:
    """`--vlm openai`: chat.completions through the openai SDK (cfg.base_url, cfg.model)."""

    name = "openai"
    cacheable = True

    def __init__(self, cfg: BackendConfig) -> None:
        if not cfg.model:
            raise BackendConfigError(
                "openai: no model given; pass --model NAME with the model the server serves "
                "(e.g. --model qwen2.5-vl)"
            )
        self.model = cfg.model
        self._detail = DETAIL[cfg.media_resolution] if cfg.media_resolution else None
        self._effort = cfg.reasoning_effort
        self._key = cfg.api_key or None
        self._base_url = cfg.base_url
        #: Where the queries go when not OpenAI's own endpoint (recorded in the sidecar).
        self.server = origin(cfg.base_url) if cfg.base_url else None
        try:
            self._session = new_session(self._make_client)
        except ValueError as e:
            raise BackendConfigError(
                f"openai: cannot set up the client: {one_line(str(e), self._key)}"
            ) from None
        self._where = origin(str(self._session.sdk.base_url))

    def _make_client(self, http: httpx2.AsyncClient) -> AsyncOpenAI:
        from openai import AsyncOpenAI

        return AsyncOpenAI(
            base_url=self._base_url,
            api_key=self._key or NO_KEY,
            max_retries=0,
            http_client=http,
        )

    def params(self) -> dict[str, str]:
        # Only when set, so that the default settings keep the cache keys they always had.
        if self._effort is not None:
            out = {"reasoning_effort": self._effort}
        else:
            out = {"temperature": f"{TEMPERATURE:g}", "max_tokens": str(MAX_TOKENS)}
        if self._detail is not None:
            out["detail"] = self._detail
        return out

    def prepare(self, episode: Episode, episode_key: str) -> None:
        return None

    @staticmethod
    def messages(
        request: VlmRequest, detail: str | None = None
    ) -> list[ChatCompletionMessageParam]:
        """The one user message for `request`: (caption, image) per image, then the prompt;
        `detail` ("low", "auto", "high") goes with each image when given."""
        content: list[ChatCompletionContentPartParam] = []
        for image in request.images:
            content.append({"type": "text", "text": image.caption})
            url = "data:image/jpeg;base64," + base64.b64encode(image.jpeg).decode("ascii")
            if detail is None:
                content.append({"type": "image_url", "image_url": {"url": url}})
            else:
                content.append(
                    {"type": "image_url", "image_url": {"url": url, "detail": detail}}  # type: ignore[typeddict-item]
                )
        content.append({"type": "text", "text": request.text})
        return [{"role": "user", "content": content}]

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        import openai

        messages = self.messages(request, self._detail)
        extra: dict[str, Any] = (
            {"temperature": TEMPERATURE, "max_tokens": MAX_TOKENS}
            if self._effort is None
            else {"reasoning_effort": self._effort}
        )
        self._session = session = session_for_loop(self._session, self._make_client)
        try:
            # asyncio.timeout is the hard cut: httpx timeouts restart with every byte a slow
            # server sends; the SDK timeout lets httpx clean up first.
            async with asyncio.timeout(timeout_s):
                completion = await session.sdk.chat.completions.create(
                    model=self.model,
                    messages=messages,
                    timeout=timeout_s,
                    **extra,
                )
        except (TimeoutError, openai.APITimeoutError):  # whichever deadline fired first
            raise RetryableError(
                f"openai: no answer from {self._where} within {timeout_s:g} s"
            ) from None
        except openai.APIStatusError as e:
            raise self._status_error(e) from None
        except openai.APIConnectionError as e:
            cause = e.__cause__ or e
            mapped = transport_error("openai", self._where, cause, self._key)
            raise (mapped or RetryableError(f"openai: connection error to {self._where}")) from None
        except (openai.APIResponseValidationError, ValueError) as e:
            raise RetryableError(
                f"openai: unreadable response from {self._where}: {one_line(str(e), self._key, 80)}"
            ) from None
        except Exception as e:
            mapped = transport_error("openai", self._where, e, self._key)
            if mapped is None:
                raise
            raise mapped from None
        choices = getattr(completion, "choices", None)
        if not isinstance(choices, list):
            raise RetryableError(f"openai: unreadable response from {self._where} (no choices)")
        if not choices:
            raise RetryableError(f"openai: response without choices from {self._where}")
        message = choices[0].message
        usage = completion.usage
        return VlmReply(
            text=(message.content if message is not None else None) or "",
            tokens_in=(usage.prompt_tokens or 0) if usage else 0,
            tokens_out=(usage.completion_tokens or 0) if usage else 0,
        )

    def _status_error(self, e: Any) -> VlmError:
        body = e.body
        if isinstance(body, dict):
            detail = str(body.get("message") or body.get("error") or "")
        else:
            detail = str(body or "")
        return classify_status(
            "openai",
            int(e.status_code),
            detail=detail,
            retry_after=parse_retry_after(e.response.headers),
            key_hint=f"{KEY_HINT} ({self._where})",
            secret=self._key,
        )

    async def aclose(self) -> None:
        session = self._session
        if session.loop not in (None, asyncio.get_running_loop()):
            return  # made by a finished loop: nothing left to close from here
        await session.sdk.close()
        await session.http.aclose()
