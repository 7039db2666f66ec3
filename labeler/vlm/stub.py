"""The stub VLM: answers from the ground truth that sim episodes record on /bpp/ground_truth.

The answer at query time t is the task's signal in the newest ground-truth record at or
before t, flipped with probability `stub_fpr` (truth NO) or `stub_fnr` (truth YES). The noise
depends only on (seed, episode, t), so answers do not depend on concurrency or order.
"""

from __future__ import annotations

import asyncio
import hashlib
import random

import numpy as np

from data_schemas.episode import Episode, newest_at_or_before
from data_schemas.errors import EpisodeError
from labeler.vlm.base import BackendConfig, VlmReply, VlmRequest


class StubBackend:
    name = "stub"
    cacheable = False  # answers come from ground truth, not from the images

    def __init__(self, cfg: BackendConfig) -> None:
        for what, p in (("--stub-fpr", cfg.stub_fpr), ("--stub-fnr", cfg.stub_fnr)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{what} must be within [0, 1], got {p}")
        self.cfg = cfg
        self.model = cfg.model or "ground-truth"
        # episode key -> (times (N,) int64 ns, signal values (N,) bool)
        self._truth: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    def params(self) -> dict[str, str]:
        c = self.cfg
        return {
            "signal": c.stub_signal or "",
            "fpr": f"{c.stub_fpr:g}",
            "fnr": f"{c.stub_fnr:g}",
            "seed": str(c.seed),
        }

    def prepare(self, episode: Episode, episode_key: str) -> None:
        signal = self.cfg.stub_signal
        if not signal:
            raise EpisodeError(
                f"{episode.path}: this task has no ground-truth signal for the "
                "stub VLM; use --vlm gemini or --vlm openai, or give the task "
                "a 'signal' in --task-file"
            )
        records = episode.ground_truth()
        if not records or signal not in records[0][1]["signals"]:
            raise EpisodeError(
                f"{episode.path}: {episode.path.name} has no ground-truth signal "
                f"{signal!r}; it was not recorded for this task"
            )
        times = np.array([t for t, _ in records], dtype=np.int64)
        values = np.array([bool(r["signals"].get(signal, False)) for _, r in records])
        self._truth[episode_key] = (times, values)

    def truth_at(self, episode_key: str, t_ns: int) -> bool:
        times, values = self._truth[episode_key]
        i = newest_at_or_before(times, t_ns)
        return bool(values[i]) if i >= 0 else False

    async def ask(self, request: VlmRequest, timeout_s: float) -> VlmReply:
        truth = self.truth_at(request.episode_key, request.t_ns)
        seed = hashlib.sha256(f"{self.cfg.seed}:{request.episode_key}:{request.t_ns}".encode())
        u = random.Random(seed.digest()).random()
        flip = u < (self.cfg.stub_fnr if truth else self.cfg.stub_fpr)
        if self.cfg.stub_latency_s > 0:
            await asyncio.sleep(min(self.cfg.stub_latency_s, timeout_s))
        return VlmReply("YES" if truth != flip else "NO")

    async def aclose(self) -> None:
        self._truth.clear()

    def forget(self, episode_key: str) -> None:
        self._truth.pop(episode_key, None)
