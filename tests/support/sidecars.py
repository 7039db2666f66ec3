"""A small valid sidecar record (1 Hz queries, vlm keyframes), for the sidecar format tests and
the sidecar fuzz of reliability row 8."""

from __future__ import annotations

from data_schemas import sidecar as sc


def make_sidecar(n_queries: int = 5, keyframes: tuple[int, ...] = (2,)) -> sc.Sidecar:
    qs = tuple(
        sc.Query(
            k * 10**9, "yes" if k in keyframes else "no", "YES" if k in keyframes else "NO", 12.5
        )
        for k in range(n_queries)
    )
    return sc.Sidecar(
        episode=sc.EpisodeRef("ep.mcap", "ab" * 32, 0, n_queries * 10**9),
        task=sc.TaskRef("drawer_search", "cd" * 32),
        detector=sc.LabelerInfo(
            "stub", "ground-truth", 1.0, ("/cam_wrist",), params=(("fpr", "0"),)
        ),
        queries=qs,
        keyframes=tuple(sc.Keyframe(k * 10**9, k * 50, "vlm") for k in keyframes),
        complete=True,
    )
