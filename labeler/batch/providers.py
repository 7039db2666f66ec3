"""The batch provider registry: backend name -> provider factory (the contract is
`labeler.batch.base`). Provider SDKs are imported inside the factories."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from labeler.batch.base import BatchProvider
from labeler.errors import BatchApiError

if TYPE_CHECKING:
    from labeler.vlm.base import BackendConfig, VlmBackend


def _gemini(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    from labeler.batch.gemini_jobs import GeminiBatch

    return GeminiBatch(backend, cfg)


def _openai(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    from labeler.batch.openai_jobs import OpenAIBatch

    return OpenAIBatch(backend, cfg)


PROVIDERS: dict[str, Callable[[VlmBackend, BackendConfig], BatchProvider]] = {
    "gemini": _gemini,
    "openai": _openai,
}


def make_provider(backend: VlmBackend, cfg: BackendConfig) -> BatchProvider:
    """The batch provider for `backend` (same model and generation settings)."""
    try:
        factory = PROVIDERS[backend.name]
    except KeyError:
        raise BatchApiError(
            f"--batch: backend {backend.name!r} has no batch API; use --vlm gemini or openai"
        ) from None
    return factory(backend, cfg)
