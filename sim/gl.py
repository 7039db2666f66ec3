"""The OpenGL backend for MuJoCo's offscreen rendering, chosen before mujoco is imported.

`MUJOCO_GL` when the user set it, else EGL (Mesa's software EGL on CPU machines, the NVIDIA
driver on GPU ones) when libEGL is present, else OSMesa; without a usable library,
`MUJOCO_GL=disable`, so physics still works and only rendering fails (`sim.render`). Kept
apart from `sim.render` so that `import sim` sets the backend without loading mujoco itself
(a `--help` or the task names need no physics engine).
"""

from __future__ import annotations

import ctypes.util
import os

INSTALL_HINT = (
    "install EGL (apt-get install libegl1 libgl1-mesa-dri libegl-mesa0) or OSMesa "
    "(apt-get install libosmesa6 and set MUJOCO_GL=osmesa)"
)
#: The shared library each headless backend loads.
_LIBRARY = {"egl": "EGL", "osmesa": "OSMesa"}


def choose_backend() -> tuple[str, str | None]:
    """Set `MUJOCO_GL` (and `PYOPENGL_PLATFORM`); returns (backend, why it cannot render).

    Never raises: when no backend can work, `MUJOCO_GL` becomes `disable` (mujoco then loads
    without touching OpenGL) and the reason is returned for `CameraRenderer` to report.
    """
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    problem: str | None = None
    if not backend:
        backend = next((b for b, lib in _LIBRARY.items() if ctypes.util.find_library(lib)), "")
        if not backend:
            problem = "no OpenGL library for headless rendering found"
    elif backend in _LIBRARY and not ctypes.util.find_library(_LIBRARY[backend]):
        problem = f"MUJOCO_GL={backend} but lib{_LIBRARY[backend]} is not installed"
    if problem is not None:
        os.environ["MUJOCO_GL"] = "disable"
        return "disable", problem
    os.environ["MUJOCO_GL"] = backend
    if backend in _LIBRARY:
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend, None


BACKEND, UNAVAILABLE = choose_backend()
