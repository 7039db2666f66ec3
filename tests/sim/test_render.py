"""Headless rendering: backend choice and the one-line error when no backend works."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np

import sim
from sim import render


def test_backend_is_chosen_before_mujoco_loads() -> None:
    assert render.BACKEND in ("egl", "osmesa", "glfw", "glx")
    assert os.environ["MUJOCO_GL"] == render.BACKEND


def test_top_and_wrist_cameras_see_different_views() -> None:
    env = sim.make_env("ingredient_insertion", seed=0, image_size=32)
    obs = env.reset()
    top, wrist = (obs.images[t].astype(int) for t in sorted(obs.images))
    assert np.abs(top - wrist).mean() > 10
    env.close()


def test_a_backend_that_cannot_render_gives_one_line_naming_the_packages() -> None:
    code = (
        "import sim, sys\n"
        "from sim.render import RenderError\n"
        "try:\n"
        "    sim.make_env('variable_password', image_size=16).reset()\n"
        "except RenderError as e:\n"
        "    print(e); sys.exit(3)\n"
    )
    # glfw needs a display; the test machines have none, so this backend must fail cleanly.
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["MUJOCO_GL"] = "glfw"
    env.pop("PYOPENGL_PLATFORM", None)
    p = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 3, p.stderr[-2000:]
    line = p.stdout.strip()
    assert len(line.splitlines()) == 1
    assert "MUJOCO_GL=glfw" in line and "libegl1 libgl1-mesa-dri libegl-mesa0" in line
    assert "libosmesa6" in line
