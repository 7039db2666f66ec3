"""The VLM backend contract: the Protocol, the settings a factory receives, the request/reply
records, what a backend can do (`Capabilities`), an optional per-episode hook and the errors
backends raise.

A backend turns one `VlmRequest` (prompt text plus captioned images) into one `VlmReply`
(raw text, token usage). Retries, rate limits, caching and parsing live in the engine, not
in backends: a backend makes exactly one attempt per `ask` and classifies failures into
the error types below so the engine knows whether to retry, give up on the query, or stop.
"""

from __future__ import annotations

import ipaddress
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal, Protocol, runtime_checkable
from urllib.parse import urlsplit

if TYPE_CHECKING:
    from data_schemas.episode import Episode

Role = Literal["previous", "current"]

#: Appended to the prompt when an answer could not be parsed and the query is asked again.
STRICT_SUFFIX = (
    "Your previous reply could not be read. Answer with the single word YES or the single "
    "word NO, in capitals, and nothing else."
)


@dataclass(frozen=True)
class ImagePart:
    """One image sent with a query: JPEG bytes of `camera` (a topic) at log time `t_ns`, ns."""

    camera: str
    role: Role
    jpeg: bytes
    t_ns: int

    @property
    def caption(self) -> str:
        what = "Previous observation" if self.role == "previous" else "Current observation to label"
        return f"{what} (camera {self.camera}):"


@dataclass(frozen=True)
class VlmRequest:
    """A yes/no question about one query time.

    `prompt` is the task's full prompt; `images` are in the order they are shown, each
    preceded by its caption. `attempt` counts re-asks after unparseable answers (0 first);
    `strict` asks for a bare YES/NO. `episode_key` and `t_ns` identify the query (the stub
    answers from them; remote backends ignore them).
    """

    prompt: str
    images: tuple[ImagePart, ...]
    episode_key: str
    t_ns: int
    strict: bool = False

    @property
    def text(self) -> str:
        return f"{self.prompt}\n{STRICT_SUFFIX}" if self.strict else self.prompt


@dataclass(frozen=True)
class VlmReply:
    """What a backend answered. Token counts are as the provider reported them (0 unknown)."""

    text: str
    tokens_in: int = 0
    tokens_out: int = 0


@dataclass(frozen=True)
class BackendConfig:
    """Settings a backend factory receives (from the `bpp-label` flags and the environment)."""

    #: Model name; "" picks the backend's default.
    model: str = ""
    #: Server URL override (OpenAI-compatible servers; Gemini through its HTTP options).
    base_url: str | None = None
    #: Secret from the environment; never logged, cached or written.
    api_key: str | None = field(default=None, repr=False)
    #: Stub: probability of answering YES when the truth is NO, and NO when it is YES.
    stub_fpr: float = 0.0
    stub_fnr: float = 0.0
    #: Stub: seconds each answer takes.
    stub_latency_s: float = 0.0
    #: Seed of the stub's noise.
    seed: int = 0
    #: Stub: the ground-truth signal it answers from (the task's `signal`).
    stub_signal: str | None = None
    #: The task being labeled or evaluated (name, prompt sha256); a backend trained for
    #: one task (the distilled detector) refuses another. None: not told.
    task_name: str | None = None
    task_prompt_sha256: str | None = None
    #: Longest side of images sent, px; None sends recorded JPEG bytes untouched.
    max_image_side: int | None = None
    #: Image detail the model reads: "low" | "medium" | "high"; None: the provider's default
    #: (Gemini `media_resolution`; OpenAI-compatible `detail`: low, auto, high).
    media_resolution: str | None = None
    #: Thinking/reasoning effort: "none" | "minimal" | "low" | "medium" | "high"; None: the
    #: model's default (Gemini 3 `thinking_level`, Gemini 2.5 `thinking_budget`, OpenAI
    #: `reasoning_effort`).
    reasoning_effort: str | None = None


#: Where a backend's model answers: "local" in this process, in milliseconds (the stub, the
#: distilled detector); "server" at its `base_url`, which may be this machine
#: (OpenAI-compatible servers such as vLLM or Ollama); "remote" at the provider whatever
#: `base_url` says (a Gemini base URL is a proxy in front of Google's API).
Location = Literal["local", "server", "remote"]
#: Input tokens one image costs: (model, media_resolution or None, (W, H) px) -> tokens.
ImageTokens = Callable[[str, str | None, tuple[int, int]], int]


def is_loopback(url: str | None) -> bool:
    """Whether `url` names this machine: localhost, 127.0.0.0/8 or ::1 (False for None or
    an unreadable URL)."""
    if not url:
        return False
    try:
        host = urlsplit(url if "//" in url else f"//{url}").hostname
    except ValueError:
        return False
    if host is None:
        return False
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@dataclass(frozen=True)
class Capabilities:
    """What a backend can do, declared once per backend: beside `BACKENDS` for built-ins,
    as a `capabilities` class attribute for entry-point backends. Everything that differs
    by backend asks this record, never the backend's name. The defaults are what an
    unknown backend gets: remote, no batch API, not billed, no key."""

    #: Where its model answers (`Location`); sets the training latency default.
    location: Location = "remote"
    #: Its batch provider's name in `labeler.batch.providers.PROVIDERS`; None: no --batch.
    batch: str | None = None
    #: Input tokens an image costs on it (`labeler.vlm.tokens`); None: it bills nothing,
    #: so a run costs nothing and a dry run estimates no tokens.
    image_tokens: ImageTokens | None = None
    #: Environment variables holding its API key, in order of preference.
    key_env: tuple[str, ...] = ()
    #: Answers from the images it is sent, so it can run on live frames; False for the
    #: stub, which answers from an episode's recorded ground truth.
    reads_images: bool = True

    def answers_locally(self, base_url: str | None = None) -> bool:
        """Whether answers come from this machine: a local backend, or a server backend
        whose `base_url` is loopback."""
        return self.location == "local" or (self.location == "server" and is_loopback(base_url))


class VlmError(Exception):
    """A failed attempt. Messages never contain API keys."""


class RetryableError(VlmError):
    """Worth trying again: 408, 429, 5xx, timeouts, connection errors, empty candidates.

    `retry_after`: seconds the server asked to wait (Retry-After), if any.
    """

    def __init__(self, message: str, retry_after: float | None = None, status: int | None = None):
        super().__init__(message)
        self.retry_after = retry_after
        self.status = status


class RequestRejected(VlmError):
    """The server refused this request as malformed (400, 404, 413, 422): never retried."""


class AuthError(VlmError):
    """401/403: the key is missing, wrong or lacks access. Stops the whole run."""


class VlmBackend(Protocol):
    """A keyframe detector that answers yes/no questions about images."""

    #: Registry name: "gemini", "openai", "stub", ...
    name: str
    #: Model identifier as the provider knows it.
    model: str
    #: Whether replies may be served from the response cache.
    cacheable: bool

    def params(self) -> dict[str, str]:
        """Generation settings that change answers (temperature, stub rates, seed, ...).

        They enter the cache key and the sidecar's `detector.params`.
        """
        ...

    def prepare(self, episode: Episode, episode_key: str) -> None:
        """Called once per episode before its queries (the stub reads ground truth here).

        Raises `data_schemas.errors.EpisodeError` to refuse an episode.
        """
        ...

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        """One attempt, cut off after `timeout_s` seconds (raise RetryableError then)."""
        ...

    async def aclose(self) -> None: ...


@runtime_checkable
class ForgetsEpisodes(Protocol):
    """A backend that holds per-episode state (the stub: the episode's ground truth) and
    drops it once the episode's queries are answered."""

    def forget(self, episode_key: str) -> None: ...
