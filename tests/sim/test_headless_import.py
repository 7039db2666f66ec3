"""`import sim` on a machine without OpenGL: physics and the task list work, rendering says
which packages to install (one line)."""

from __future__ import annotations

import os
import subprocess
import sys

# Runs in a fresh interpreter whose dynamic-library lookup finds no EGL and no OSMesa, as on a
# server without Mesa; everything else (mujoco, numpy) is the real thing.
_NO_GL = (
    "import ctypes.util, sys\n"
    "_find = ctypes.util.find_library\n"
    "ctypes.util.find_library = lambda n: None if n in ('EGL', 'OSMesa', 'GL') else _find(n)\n"
)


def _run(code: str, **env_over: str) -> subprocess.CompletedProcess[str]:
    env = {k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")}
    env.update(env_over)
    return subprocess.run(
        [sys.executable, "-c", _NO_GL + code], env=env, capture_output=True, text=True, timeout=120
    )


def test_import_sim_without_opengl_keeps_physics_and_refuses_only_rendering() -> None:
    code = (
        "import mujoco, sim\n"
        "from sim.render import RenderError\n"
        "from sim.scene import build_model\n"
        "print(sim.list_tasks())\n"
        "print(__import__('os').environ['MUJOCO_GL'])\n"
        "try:\n"
        "    sim.make_env('drawer_search', image_size=16).reset()\n"
        "except RenderError as e:\n"
        "    print(e); sys.exit(3)\n"
    )
    p = _run(code)
    assert p.returncode == 3, p.stderr[-2000:]
    tasks, gl, err, *rest = p.stdout.splitlines()
    assert "drawer_search" in tasks and not rest
    assert gl == "disable"
    assert err.startswith("cannot render offscreen: no OpenGL library")
    assert "apt-get install libegl1" in err and "libosmesa6" in err


def test_a_requested_backend_whose_library_is_missing_is_named() -> None:
    p = _run(
        "import sim\n"
        "from sim.render import RenderError\n"
        "try:\n"
        "    sim.make_env('drawer_search', image_size=16).reset()\n"
        "except RenderError as e:\n"
        "    print(e); sys.exit(3)\n",
        MUJOCO_GL="egl",
    )
    assert p.returncode == 3, p.stderr[-2000:]
    assert "MUJOCO_GL=egl but libEGL is not installed" in p.stdout
