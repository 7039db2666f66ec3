"""Which streams of an episode a run trains on: the rules live in `data_schemas.streams`
(shared with `bpp-label export --to lerobot`); this module keeps the trainer's names."""

from __future__ import annotations

from data_schemas.streams import (
    ACTION,
    ACTION_TOPIC,
    MAX_LISTED,
    PER_EPISODE,
    PROPRIO,
    PROPRIO_TOPIC,
    AmbiguousStream,
    Role,
    Sources,
    candidates,
    episode_sources,
    listing,
    pick_cameras,
    pick_sources,
    pick_topic,
    vector_topics,
)

__all__ = [
    "ACTION",
    "ACTION_TOPIC",
    "MAX_LISTED",
    "PER_EPISODE",
    "PROPRIO",
    "PROPRIO_TOPIC",
    "AmbiguousStream",
    "Role",
    "Sources",
    "candidates",
    "episode_sources",
    "listing",
    "pick_cameras",
    "pick_sources",
    "pick_topic",
    "vector_topics",
]
