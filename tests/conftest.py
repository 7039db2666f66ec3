"""Shared fixtures: tiny real episodes in every format."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from hypothesis import settings

from tests.episode_factory import FORMATS, EpisodeSpec, Format, episode_path, write_episode

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])

# No per-example wall-clock deadline: on a loaded 2-core machine one example of a property
# test can take 100x its usual time (a first call that imports, a scheduler stall), and a
# deadline would report that as a failure of the property.
settings.register_profile("bpp", deadline=None)
settings.load_profile("bpp")


@pytest.fixture(params=FORMATS)
def fmt(request: pytest.FixtureRequest) -> Format:
    return request.param  # type: ignore[no-any-return]


@pytest.fixture
def make_episode(tmp_path: Path):  # type: ignore[no-untyped-def]
    """Factory: make_episode(name, fmt="mcap", **spec_fields) -> path."""

    def make(
        name: str = "ep", fmt: Format = "mcap", folder: Path | None = None, **spec: object
    ) -> Path:
        return write_episode(episode_path(folder or tmp_path, name, fmt), fmt, EpisodeSpec(**spec))  # type: ignore[arg-type]

    return make
