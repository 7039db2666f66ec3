"""Where an episode's sidecar goes under `--out`, and the name a summary gives the episode.

Sidecars under `--out` mirror each episode's path relative to the *parent* of the root it
was found under (docs/design.md, Sidecars). The root is the folder PATH given on the
command line that discovery searched, or, for an episode named directly, the folder holding
it. So
`bpp-label day1/ day2/ --out labels/` writes `labels/day1/ep_0.hdf5.<task>.keyframes.json`
and `labels/day2/...`; a LeRobot dataset's episodes land under `labels/<dataset>/`; and
naming `day1/ep_0.hdf5` alone lands where labeling `day1/` would.

Paths are made absolute without following symlinks, so a linked episode mirrors where it
was found, not where its target lives.
"""

from __future__ import annotations

import os
from pathlib import Path


def _abs(p: Path) -> Path:
    return Path(os.path.abspath(p))


def mirror_base(episode: Path, root: Path) -> Path:
    """The folder an episode's mirrored path is taken relative to: the root's parent (for
    an episode that is itself the root, the parent of the folder holding it)."""
    r = _abs(root)
    if r == _abs(episode):
        r = r.parent
    return r.parent


def mirrored(episode: Path, root: Path | None) -> Path:
    """`episode` relative to `mirror_base(episode, root)` (its name alone when it lies
    outside it, or when `root` is None)."""
    if root is None:
        return Path(episode.name)
    ep = _abs(episode)
    try:
        return ep.relative_to(mirror_base(episode, root))
    except ValueError:
        return Path(episode.name)


def display_name(episode: Path, root: Path | None) -> str:
    """How summaries name an episode: its mirrored path (`day1/ep_0.hdf5`)."""
    return mirrored(episode, root).as_posix()
