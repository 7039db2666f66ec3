"""The batch provider registry: provider name -> provider factory (the contract is
`labeler.batch.base`). A backend names its provider in its capabilities
(`Capabilities.batch`). Provider SDKs are imported inside the factories."""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

from labeler.batch.base import BatchProvider
from labeler.errors import BatchApiError
from labeler.vlm import batch_backends, capabilities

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
    """The batch provider `backend` declares (same model and generation settings)."""
    provider = capabilities(backend.name).batch
    if provider is None or provider not in PROVIDERS:
        raise BatchApiError(
            f"--batch: backend {backend.name!r} has no batch API; use --vlm "
            + " or ".join(batch_backends())
        )
    return PROVIDERS[provider](backend, cfg)
