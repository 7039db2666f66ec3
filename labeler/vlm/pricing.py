"""What a labeling run costs: tokens per image by backend and setting, a price table, and a
backend wrapper that counts the tokens providers report.

Image tokens follow the backend's declared rule (`Capabilities.image_tokens`, the rules in
`labeler.vlm.tokens`); a backend without one bills nothing and its runs cost $0.

Thinking tokens are billed as output. A dry run cannot know them, so it assumes
`OUTPUT_TOKENS[effort]` per query (answer included); the summary of a real run uses the
counts the provider reported. Prices are USD per million tokens, from the providers' price
lists (standard tier, prompts under 200k tokens); batch jobs cost `BATCH_DISCOUNT` of that.
Override with `--price-in` / `--price-out` when they change or for another model.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from data_schemas.text_table import text_table
from labeler.vlm import capabilities
from labeler.vlm.base import VlmReply, VlmRequest

if TYPE_CHECKING:
    from data_schemas.episode import Episode
    from labeler.vlm.base import VlmBackend

MediaResolution = Literal["low", "medium", "high"]
Effort = Literal["none", "minimal", "low", "medium", "high"]
MEDIA_RESOLUTIONS: tuple[str, ...] = ("low", "medium", "high")
EFFORTS: tuple[str, ...] = ("none", "minimal", "low", "medium", "high")

BATCH_DISCOUNT = 0.5
#: Output tokens per query a dry run assumes, by reasoning effort (None: the model's
#: default, which for Gemini 2.5+/3 means dynamic thinking).
OUTPUT_TOKENS: dict[str | None, int] = {
    "none": 2,
    "minimal": 20,
    "low": 150,
    "medium": 500,
    "high": 1000,
    None: 600,
}
#: Sides (W, H) a dry run assumes for images when it does not decode any, px.
ASSUMED_IMAGE = (640, 480)


@dataclass(frozen=True)
class Price:
    """USD per million input and output tokens (thinking counts as output)."""

    input_per_mtok: float
    output_per_mtok: float


#: Matched by the longest prefix of the model name.
PRICES: dict[str, Price] = {
    "gemini-3-pro": Price(2.00, 12.00),
    "gemini-3-flash": Price(0.50, 3.00),
    "gemini-2.5-pro": Price(1.25, 10.00),
    "gemini-2.5-flash-lite": Price(0.10, 0.40),
    "gemini-2.5-flash": Price(0.30, 2.50),
    "gemini-2.0-flash": Price(0.10, 0.40),
    "gpt-5-mini": Price(0.25, 2.00),
    "gpt-5-nano": Price(0.05, 0.40),
    "gpt-5": Price(1.25, 10.00),
    "gpt-4.1-mini": Price(0.40, 1.60),
    "gpt-4.1": Price(2.00, 8.00),
    "gpt-4o-mini": Price(0.15, 0.60),
    "gpt-4o": Price(2.50, 10.00),
}


def price_for(
    model: str, input_override: float | None = None, output_override: float | None = None
) -> Price | None:
    """The table's price for `model` with the overrides applied; None when neither the table
    nor both overrides give one (a local server's model, say)."""
    match = max((p for p in PRICES if model.startswith(p)), key=len, default=None)
    base = PRICES[match] if match else None
    tin = input_override if input_override is not None else base.input_per_mtok if base else None
    tout = (
        output_override if output_override is not None else base.output_per_mtok if base else None
    )
    if tin is None or tout is None:
        return None
    return Price(tin, tout)


def bills_tokens(backend: str) -> bool:
    """Whether `backend`'s provider bills tokens (it declares an image token rule)."""
    return capabilities(backend).image_tokens is not None


def image_tokens(
    backend: str, model: str, media_resolution: str | None, size: tuple[int, int] = ASSUMED_IMAGE
) -> int:
    """Input tokens one image of `size` (W, H px) costs on `backend`/`model` (0 when the
    backend bills nothing)."""
    rule = capabilities(backend).image_tokens
    return rule(model, media_resolution, size) if rule is not None else 0


@dataclass(frozen=True)
class Usage:
    """Requests sent and tokens billed (or estimated) for them."""

    requests: int
    tokens_in: int
    tokens_out: int

    def cost(self, price: Price, batch: bool = False) -> float:
        usd = (
            self.tokens_in * price.input_per_mtok + self.tokens_out * price.output_per_mtok
        ) / 1e6
        return usd * (BATCH_DISCOUNT if batch else 1.0)


def estimate(
    backend: str,
    model: str,
    media_resolution: str | None,
    effort: str | None,
    requests: int,
    images: int,
    text_tokens_per_request: int,
    size: tuple[int, int] = ASSUMED_IMAGE,
) -> Usage:
    """Tokens `requests` queries showing `images` images in all would be billed."""
    return Usage(
        requests,
        images * image_tokens(backend, model, media_resolution, size)
        + requests * text_tokens_per_request,
        requests * OUTPUT_TOKENS.get(effort, OUTPUT_TOKENS[None]),
    )


def text_tokens(prompt: str, captions: Sequence[str]) -> int:
    """Rough text tokens of one request (4 characters a token, the providers' rule of thumb)."""
    return (len(prompt) + sum(len(c) for c in captions)) // 4 + 8


def money(usd: float | None) -> str:
    if usd is None:
        return "?"
    if usd == 0:
        return "$0"
    return f"${usd:,.2f}" if usd >= 0.01 else f"${usd:.4f}"


def cost_line(what: str, usage: Usage, price: Price | None, batch: bool, model: str) -> str:
    """One summary line: tokens and the cost at the table's (or the given) prices."""
    tokens = f"{usage.tokens_in:,} input + {usage.tokens_out:,} output tokens"
    if price is None:
        return (
            f"{what}: {tokens}; no price known for model {model!r}: pass --price-in and "
            "--price-out (USD per million tokens)"
        )
    tier = " (batch)" if batch else ""
    return (
        f"{what}: {tokens}, {money(usage.cost(price, batch))}{tier} at "
        f"${price.input_per_mtok:g}/${price.output_per_mtok:g} per million in/out"
    )


class Metered:
    """A `VlmBackend` that adds up the tokens the provider reported for every answer."""

    def __init__(self, inner: VlmBackend) -> None:
        self.inner = inner
        self.name = inner.name
        self.model = inner.model
        self.cacheable = inner.cacheable
        self.requests = 0
        self.tokens_in = 0
        self.tokens_out = 0

    @property
    def usage(self) -> Usage:
        return Usage(self.requests, self.tokens_in, self.tokens_out)

    def params(self) -> dict[str, str]:
        return self.inner.params()

    def prepare(self, episode: Episode, episode_key: str) -> None:
        self.inner.prepare(episode, episode_key)

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        reply = await self.inner.ask(request, timeout_s)
        self.requests += 1
        self.tokens_in += reply.tokens_in
        self.tokens_out += reply.tokens_out
        return reply

    async def aclose(self) -> None:
        await self.inner.aclose()

    def __getattr__(self, name: str) -> object:  # backend-specific extras (the stub's)
        return getattr(self.inner, name)


#: The rows a dry run compares the chosen setting with: (backend, model, media, effort).
REFERENCE_SETTINGS: tuple[tuple[str, str, str | None, str | None], ...] = (
    ("gemini", "gemini-3-flash-preview", "low", "low"),
    ("gemini", "gemini-3-flash-preview", None, None),
    ("gemini", "gemini-3-pro-preview", "low", "low"),
    ("gemini", "gemini-3-pro-preview", None, None),
    ("gemini", "gemini-2.5-flash", None, None),
    ("openai", "gpt-4o-mini", "low", None),
    ("openai", "gpt-4o", None, None),
)


@dataclass(frozen=True)
class RunCost:
    """The cost settings of one `bpp-label` run (backend, model, flags, price overrides)."""

    backend: str
    model: str
    media_resolution: str | None
    effort: str | None
    prompt: str
    batch: bool = False
    price_in: float | None = None
    price_out: float | None = None

    def price(self, model: str | None = None) -> Price | None:
        if model is not None and model != self.model:
            return price_for(model)
        return price_for(self.model, self.price_in, self.price_out)

    def dry_run(self, requests: int, images: int) -> str:
        """Tokens and cost of sending `requests` queries with `images` images, for this run's
        setting and the reference settings, standard and batch prices."""
        if not requests:
            return "estimated cost: nothing to send"
        per_request = text_tokens(self.prompt, ["Current observation to label (camera x):"] * 2)
        rows: list[tuple[str, ...]] = []
        mine = (self.backend, self.model, self.media_resolution, self.effort)
        settings = [mine] + [s for s in REFERENCE_SETTINGS if s != mine]
        for backend, model, media, effort in settings:
            if not bills_tokens(backend):
                rows.append((f"{backend} (this run)", model or "-", "-", "-", "0", "0", "$0", "$0"))
                continue
            u = estimate(backend, model, media, effort, requests, images, per_request)
            price = self.price(model)
            rows.append(
                (
                    backend + (" (this run)" if (backend, model, media, effort) == mine else ""),
                    model,
                    media or "default",
                    effort or "default",
                    f"{u.tokens_in:,}",
                    f"{u.tokens_out:,}",
                    money(u.cost(price) if price else None),
                    money(u.cost(price, batch=True) if price else None),
                )
            )
        header = (
            "backend",
            "model",
            "media",
            "thinking",
            "input tok",
            "output tok",
            "cost",
            "batch",
        )
        w, h = ASSUMED_IMAGE
        return (
            f"estimated cost of {requests} queries to send ({images} images, {w}x{h} assumed "
            f"where the size matters; output tokens per query assumed by thinking setting):\n"
            + text_table(header, rows, left=4)
            + (
                f"\n? no price known for {self.model!r}: pass --price-in and --price-out (USD "
                "per million tokens)"
                if bills_tokens(self.backend) and self.price() is None
                else ""
            )
        )

    def reported(self, usage: Usage) -> str:
        """The summary line of a run from the tokens the provider reported."""
        if not bills_tokens(self.backend):
            return f"cost: none ({self.backend} answers locally)"
        return cost_line(
            f"cost of {usage.requests} requests", usage, self.price(), self.batch, self.model
        )
