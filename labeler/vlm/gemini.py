"""Gemini backend: google-genai's async client, images inline, one attempt per `ask`.

Each query is one user turn whose parts are, in order: for every image its caption text
then the JPEG bytes (`Part.from_bytes`, sent as recorded), and the task prompt last
(Google's guidance is to put the instruction after the images it refers to).

The SDK does not retry (HttpRetryOptions(attempts=1); retries live in the engine), does not
continue truncated answers and runs no function calling. It talks through our own
httpx2 client: pooled keep-alive connections without a connection cap (the engine bounds
requests in flight) and, unlike the SDK's default transport choice, never aiohttp, whose
SDK path retries connection errors on its own. The key travels in the `x-goog-api-key`
header, never in a URL, so httpx2's INFO log of request URLs cannot leak it.

Token usage: `tokens_in` is the prompt count, `tokens_out` the answer plus thinking tokens
(both are billed as output).

Cost settings (`--media-resolution`, `--reasoning-effort`; both enter `params()`, so the
cache key): `media_resolution` LOW/MEDIUM/HIGH (Gemini 3 bills an image 280/560/1,120
tokens; unset is HIGH); thinking as `thinking_level` on Gemini 3 (none is sent as MINIMAL,
the least it allows) and as `thinking_budget` on Gemini 2.x (`THINKING_BUDGETS`).
"""

from __future__ import annotations

import asyncio
from typing import TYPE_CHECKING, Any

from labeler.errors import BackendConfigError
from labeler.vlm.base import RetryableError, VlmError, VlmReply, VlmRequest
from labeler.vlm.http_errors import (
    classify_status,
    new_session,
    one_line,
    origin,
    parse_duration,
    parse_retry_after,
    session_for_loop,
    transport_error,
)

if TYPE_CHECKING:
    import httpx2
    from google import genai
    from google.genai import types as gtypes

    from data_schemas.episode import Episode
    from labeler.vlm.base import BackendConfig

DEFAULT_MODEL = "gemini-2.5-flash"
TEMPERATURE = 0.0
#: No output cap: Gemini 2.5+ models think before answering and thinking tokens count
#: against `max_output_tokens`, so a small cap yields empty answers (finish MAX_TOKENS).
MAX_OUTPUT_TOKENS: int | None = None
KEY_HINT = "check GEMINI_API_KEY (or GOOGLE_API_KEY) and that the key may use this model"
#: Gemini 2.x thinking budgets (tokens) per effort; Pro cannot turn thinking off (min 128).
THINKING_BUDGETS = {"none": 0, "minimal": 128, "low": 1024, "medium": 8192, "high": 24576}


def thinking_config(model: str, effort: str | None) -> dict[str, object] | None:
    """The `thinkingConfig` fields for `effort` on `model` (None: the model's default)."""
    if effort is None:
        return None
    if model.startswith("gemini-3"):
        return {"thinking_level": "MINIMAL" if effort == "none" else effort.upper()}
    budget = THINKING_BUDGETS[effort]
    if "pro" in model:
        budget = max(budget, 128)
    return {"thinking_budget": budget}


class GeminiBackend:
    """`--vlm gemini`: generateContent through google-genai (cfg.base_url via HttpOptions)."""

    name = "gemini"
    cacheable = True

    def __init__(self, cfg: BackendConfig) -> None:
        from google.genai import types

        if not cfg.api_key:
            raise BackendConfigError(
                "gemini: no API key; export GEMINI_API_KEY (or GOOGLE_API_KEY) and run again"
            )
        self.model = cfg.model or DEFAULT_MODEL
        self._media_resolution = cfg.media_resolution
        self._effort = cfg.reasoning_effort
        self._key = cfg.api_key
        self._base_url = cfg.base_url
        #: Where the queries go when not Google's own endpoint (recorded in the sidecar).
        self.server = origin(cfg.base_url) if cfg.base_url else None
        self._types = types
        self._where = origin(cfg.base_url) if cfg.base_url else "the Gemini API"
        try:
            self._session = new_session(self._make_client)
        except ValueError as e:
            raise BackendConfigError(
                f"gemini: cannot set up the client: {one_line(str(e), self._key)}"
            ) from None

    def _make_client(self, http: httpx2.AsyncClient) -> genai.Client:
        from google import genai

        t = self._types
        return genai.Client(
            vertexai=False,
            api_key=self._key,
            http_options=t.HttpOptions(
                base_url=self._base_url,
                retry_options=t.HttpRetryOptions(attempts=1),
                httpx_async_client=http,
            ),
        )

    def params(self) -> dict[str, str]:
        out = {
            "temperature": f"{TEMPERATURE:g}",
            "max_output_tokens": "default" if MAX_OUTPUT_TOKENS is None else str(MAX_OUTPUT_TOKENS),
        }
        # Only when set, so that the default settings keep the cache keys they always had.
        if self._media_resolution is not None:
            out["media_resolution"] = self._media_resolution
        if self._effort is not None:
            out["reasoning_effort"] = self._effort
        return out

    def prepare(self, episode: Episode, episode_key: str) -> None:
        return None

    def contents(self, request: VlmRequest) -> list[gtypes.Content]:
        """The user turn for `request`: (caption, image) per image, then the prompt."""
        t = self._types
        parts: list[gtypes.Part] = []
        for image in request.images:
            parts.append(t.Part.from_text(text=image.caption))
            parts.append(t.Part.from_bytes(data=image.jpeg, mime_type="image/jpeg"))
        parts.append(t.Part.from_text(text=request.text))
        return [t.Content(role="user", parts=parts)]

    def _config(self, timeout_s: float) -> gtypes.GenerateContentConfig:
        t = self._types
        return t.GenerateContentConfig(
            temperature=TEMPERATURE,
            max_output_tokens=MAX_OUTPUT_TOKENS,
            automatic_continuation=False,
            automatic_function_calling=t.AutomaticFunctionCallingConfig(disable=True),
            media_resolution=(
                t.MediaResolution(f"MEDIA_RESOLUTION_{self._media_resolution.upper()}")
                if self._media_resolution
                else None
            ),
            thinking_config=(
                t.ThinkingConfig(**thinking)
                if (thinking := thinking_config(self.model, self._effort))
                else None
            ),
            # Tells the server our deadline too (X-Server-Timeout); asyncio.timeout below is
            # the hard cut, since httpx timeouts restart with every byte a slow server sends.
            http_options=t.HttpOptions(timeout=max(1, round(timeout_s * 1000))),
        )

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        import httpx2
        from google.genai import errors

        contents = self.contents(request)
        config = self._config(timeout_s)
        self._session = session = session_for_loop(self._session, self._make_client)
        try:
            async with asyncio.timeout(timeout_s):
                response = await session.sdk.aio.models.generate_content(
                    model=self.model, contents=contents, config=config
                )
        except (TimeoutError, httpx2.TimeoutException):  # whichever deadline fired first
            raise RetryableError(
                f"gemini: no answer from {self._where} within {timeout_s:g} s"
            ) from None
        except errors.APIError as e:
            raise self._api_error(e) from None
        except ValueError as e:  # invalid JSON or an unexpected response shape
            raise RetryableError(
                f"gemini: unreadable response from {self._where}: {one_line(str(e), self._key, 80)}"
            ) from None
        except Exception as e:
            mapped = transport_error("gemini", self._where, e, self._key)
            if mapped is None:
                raise
            raise mapped from None
        if not response.candidates:
            feedback = response.prompt_feedback
            reason = getattr(feedback, "block_reason", None) if feedback else None
            why = f" (prompt blocked: {reason})" if reason else ""
            raise RetryableError(f"gemini: response without candidates from {self._where}{why}")
        usage = response.usage_metadata
        tokens_in = (usage.prompt_token_count or 0) if usage else 0
        tokens_out = (
            (usage.candidates_token_count or 0) + (usage.thoughts_token_count or 0) if usage else 0
        )
        return VlmReply(text=response.text or "", tokens_in=tokens_in, tokens_out=tokens_out)

    def _api_error(self, e: Any) -> VlmError:
        status = int(e.code or 0)
        headers = getattr(getattr(e, "response", None), "headers", None)
        retry_after = parse_retry_after(headers)
        if retry_after is None:
            retry_after = _retry_info_delay(e.details)
        detail = " ".join(str(x) for x in (e.status, e.message) if x)
        return classify_status(
            "gemini",
            status,
            detail=detail,
            retry_after=retry_after,
            key_hint=f"{KEY_HINT} ({self._where})",
            secret=self._key,
        )

    async def aclose(self) -> None:
        session = self._session
        if session.loop not in (None, asyncio.get_running_loop()):
            return  # made by a finished loop: nothing left to close from here
        await session.sdk.aio.aclose()
        session.sdk.close()
        await session.http.aclose()


def _retry_info_delay(details: object) -> float | None:
    """`retryDelay` of a google.rpc.RetryInfo in an error body (Gemini's 429s carry one)."""
    error = details.get("error", details) if isinstance(details, dict) else None
    items = error.get("details") if isinstance(error, dict) else None
    if not isinstance(items, list):
        return None
    for item in items:
        if isinstance(item, dict) and str(item.get("@type", "")).endswith("RetryInfo"):
            return parse_duration(item.get("retryDelay"))
    return None
