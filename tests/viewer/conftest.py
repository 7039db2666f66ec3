"""Fixtures for the viewer tests: tiny real episodes and sidecars written into tmp_path."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support.review_episodes import write_episode, write_labeled


@pytest.fixture
def episodes(tmp_path: Path) -> Path:
    """A folder with two labeled episodes and one unlabeled one."""
    root = tmp_path / "eps"
    root.mkdir()
    write_labeled(root, "ep_a.mcap", answers="nnyynn")
    write_labeled(root, "ep_b.mcap", answers="nynnyn")
    write_episode(root / "ep_c.mcap", 3.0)
    return root
