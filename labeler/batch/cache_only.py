"""A backend that never sends: the engine's view of a run whose answers came from a batch."""

from __future__ import annotations

from typing import TYPE_CHECKING

from labeler.vlm.base import RequestRejected, VlmBackend, VlmReply, VlmRequest

if TYPE_CHECKING:
    from data_schemas.episode import Episode

#: Why a query stays unknown after a batch run (the engine stores it in the sidecar).
NOT_IN_BATCH = "not answered by the batch job; run again to submit it in a new job"


class CacheOnlyBackend:
    """Wraps `inner` (same name, model and params, so cache keys match); `ask` refuses.

    Every query the cache answers is served as usual; any other one is rejected without a
    request, so it ends up "unknown" and the sidecar incomplete, to be resubmitted later.
    """

    def __init__(self, inner: VlmBackend) -> None:
        self.inner = inner
        self.name = inner.name
        self.model = inner.model
        self.cacheable = True

    def params(self) -> dict[str, str]:
        return self.inner.params()

    def prepare(self, episode: Episode, episode_key: str) -> None:
        self.inner.prepare(episode, episode_key)

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        raise RequestRejected(NOT_IN_BATCH)

    async def aclose(self) -> None:
        await self.inner.aclose()
