"""VLM backends: a Protocol (`base.VlmBackend`) and an explicit registry of factories.

Built-ins are listed in `BACKENDS`; third-party backends plug in through the
`bpp.vlm_backends` entry-point group (an entry point named NAME resolving to a factory
taking a `BackendConfig`); so does the trainer's distilled `detector`
(`trainer.distill.backend`), so the labeler never imports the trainer. Heavy SDKs are
imported inside the factories, so choosing the stub never imports google-genai or openai.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from labeler.vlm.base import BackendConfig, VlmBackend

if TYPE_CHECKING:
    from data_schemas.tasks import Task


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


def configured(vlm: str, cfg: BackendConfig, task: Task | None = None) -> BackendConfig:
    """`cfg` (settings from flags) completed for backend `vlm`: its key from the environment,
    never from a flag, and from `task` the stub's ground-truth signal and the task's name
    and prompt hash (a detector trained for one task refuses another)."""
    if task is None:
        return dataclasses.replace(cfg, api_key=api_key_from_env(vlm))
    return dataclasses.replace(
        cfg,
        api_key=api_key_from_env(vlm),
        stub_signal=task.signal,
        task_name=task.name,
        task_prompt_sha256=task.prompt_sha256,
    )


def make_backend(name: str, cfg: BackendConfig) -> VlmBackend:
    """The backend called `name`. Raises KeyError listing the known names."""
    if name in BACKENDS:
        return BACKENDS[name](cfg)
    for ep in entry_points(group="bpp.vlm_backends"):
        if ep.name == name:
            factory: Callable[[BackendConfig], VlmBackend] = ep.load()
            return factory(cfg)
    raise KeyError(f"unknown VLM backend {name!r}; known: {', '.join(backend_names())}")
