"""VLM backends: a Protocol (`base.VlmBackend`) and an explicit registry of factories, each
with its `base.Capabilities` beside it.

Built-ins are listed in `BACKENDS`; third-party backends plug in through the
`bpp.vlm_backends` entry-point group (an entry point named NAME resolving to a factory
taking a `BackendConfig`, whose `capabilities` attribute, if any, says what it can do); so
does the trainer's `distilled` detector (`trainer.distill.backend`), so the labeler never
imports the trainer. Heavy SDKs are imported inside the factories, so choosing the stub never
imports google-genai or openai.

A new built-in backend is its module plus its entry here (a factory that imports it).
Whatever differs by backend (batch jobs, pricing, API keys, the training latency default)
asks `capabilities(name)`, never compares names.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from importlib.metadata import entry_points
from typing import TYPE_CHECKING

from labeler.vlm.base import BackendConfig, Capabilities, VlmBackend
from labeler.vlm.tokens import gemini_image_tokens, openai_image_tokens

if TYPE_CHECKING:
    from data_schemas.tasks import Task

ENTRY_POINTS = "bpp.vlm_backends"


def _stub(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.stub import StubBackend

    return StubBackend(cfg)


def _gemini(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.gemini import GeminiBackend

    return GeminiBackend(cfg)


def _openai(cfg: BackendConfig) -> VlmBackend:
    from labeler.vlm.openai_compat import OpenAIBackend

    return OpenAIBackend(cfg)


@dataclasses.dataclass(frozen=True)
class Registered:
    """A built-in backend: its factory and what it can do."""

    make: Callable[[BackendConfig], VlmBackend]
    capabilities: Capabilities


BACKENDS: dict[str, Registered] = {
    "stub": Registered(_stub, Capabilities(location="local", reads_images=False)),
    "gemini": Registered(
        _gemini,
        Capabilities(
            batch="gemini",
            image_tokens=gemini_image_tokens,
            key_env=("GEMINI_API_KEY", "GOOGLE_API_KEY"),
        ),
    ),
    "openai": Registered(
        _openai,
        Capabilities(
            location="server",
            batch="openai",
            image_tokens=openai_image_tokens,
            key_env=("OPENAI_API_KEY",),
        ),
    ),
}


#: Names a backend had before it was renamed, still accepted: the distilled detector was
#: `detector`, a word that also names bpp-eval's online keyframe detectors.
ALIASES = {"detector": "distilled"}


def canonical(name: str) -> str:
    """The backend's current name for `name` (an old alias or the name itself)."""
    return ALIASES.get(name, name)


def backend_names() -> list[str]:
    return sorted({*BACKENDS, *(ep.name for ep in entry_points(group=ENTRY_POINTS))})


def capabilities(name: str) -> Capabilities:
    """What backend `name` can do. An entry-point backend is loaded to read its
    `capabilities` attribute; one without it, or a name no backend has (a sidecar written by
    a plugin not installed here), gets the defaults: remote, no batch, billed nothing."""
    name = canonical(name)
    if name in BACKENDS:
        return BACKENDS[name].capabilities
    for ep in entry_points(group=ENTRY_POINTS):
        if ep.name == name:
            declared = getattr(ep.load(), "capabilities", None)
            return declared if isinstance(declared, Capabilities) else Capabilities()
    return Capabilities()


def batch_backends() -> list[str]:
    """The built-in backends with a batch API, sorted (for messages naming the fix)."""
    return sorted(n for n, b in BACKENDS.items() if b.capabilities.batch is not None)


def api_key_from_env(backend: str) -> str | None:
    for var in capabilities(backend).key_env:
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
    """The backend called `name` (or an old alias of it). Raises KeyError listing the known
    names."""
    name = canonical(name)
    if name in BACKENDS:
        return BACKENDS[name].make(cfg)
    for ep in entry_points(group=ENTRY_POINTS):
        if ep.name == name:
            factory: Callable[[BackendConfig], VlmBackend] = ep.load()
            return factory(cfg)
    raise KeyError(f"unknown VLM backend {name!r}; known: {', '.join(backend_names())}")
