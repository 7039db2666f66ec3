"""VLM backends: a Protocol (`base.VlmBackend`) and an explicit registry of factories.

Built-ins are listed in `BACKENDS`; third-party backends plug in through the
`bpp.vlm_backends` entry-point group (an entry point named NAME resolving to a factory
taking a `BackendConfig`); so does the trainer's distilled `detector`
(`trainer.distill.backend`), so the labeler never imports the trainer. Heavy SDKs are
imported inside the factories, so choosing the stub never imports google-genai or openai.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass, field
from importlib.metadata import entry_points

from labeler.vlm.base import VlmBackend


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
    #: Longest side of images sent, px; None sends recorded JPEG bytes untouched.
    max_image_side: int | None = None
    #: Image detail the model reads: "low" | "medium" | "high"; None: the provider's default
    #: (Gemini `media_resolution`; OpenAI-compatible `detail`: low, auto, high).
    media_resolution: str | None = None
    #: Thinking/reasoning effort: "none" | "minimal" | "low" | "medium" | "high"; None: the
    #: model's default (Gemini 3 `thinking_level`, Gemini 2.5 `thinking_budget`, OpenAI
    #: `reasoning_effort`).
    reasoning_effort: str | None = None


def _stub(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.stub import StubBackend

    return StubBackend(cfg)


def _gemini(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.gemini import GeminiBackend

    return GeminiBackend(cfg)


def _openai(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.openai_compat import OpenAIBackend

    return OpenAIBackend(cfg)


BACKENDS: dict[str, Callable[[BackendConfig], VlmBackend]] = {
    "stub": _stub,
    "gemini": _gemini,
    "openai": _openai,
}

#: Environment variables holding each backend's key, in order of preference.
KEY_ENV: dict[str, tuple[str, ...]] = {
    "gemini": ("GEMINI_API_KEY", "GOOGLE_API_KEY"),
    "openai": ("OPENAI_API_KEY",),
}


def backend_names() -> list[str]:
    return sorted({*BACKENDS, *(ep.name for ep in entry_points(group="bpp.vlm_backends"))})


def api_key_from_env(backend: str) -> str | None:
    for var in KEY_ENV.get(backend, ()):
        if os.environ.get(var):
            return os.environ[var]
    return None


def make_backend(name: str, cfg: BackendConfig) -> VlmBackend:
    """The backend called `name`. Raises KeyError listing the known names."""
    if name in BACKENDS:
        return BACKENDS[name](cfg)
    for ep in entry_points(group="bpp.vlm_backends"):
        if ep.name == name:
            factory: Callable[[BackendConfig], VlmBackend] = ep.load()
            return factory(cfg)
    raise KeyError(f"unknown VLM backend {name!r}; known: {', '.join(backend_names())}")
