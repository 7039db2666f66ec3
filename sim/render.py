"""Headless offscreen rendering of a model's named cameras.

The OpenGL backend is chosen before mujoco is first imported: `MUJOCO_GL` when the user set
it, else EGL (Mesa's software EGL on CPU machines, the NVIDIA driver on GPU ones) when libEGL
is present, else OSMesa. Without a usable library, mujoco is loaded with OpenGL disabled
(`MUJOCO_GL=disable`), so `import sim`, the task registry and stepping physics still work;
only rendering raises `RenderError`, which says which Debian packages to install.
"""

from __future__ import annotations

import ctypes.util
import os
import weakref

from data_schemas.errors import BppError

INSTALL_HINT = (
    "install EGL (apt-get install libegl1 libgl1-mesa-dri libegl-mesa0) or OSMesa "
    "(apt-get install libosmesa6 and set MUJOCO_GL=osmesa)"
)
#: The shared library each headless backend loads.
_LIBRARY = {"egl": "EGL", "osmesa": "OSMesa"}


class RenderError(BppError):
    """No OpenGL backend could render offscreen."""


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


BACKEND, _UNAVAILABLE = choose_backend()

import mujoco  # noqa: E402 - the backend must be chosen before mujoco loads its GL context
import numpy as np  # noqa: E402


class CameraRenderer:
    """Renders `cameras` of `model` as `(size, size, 3) uint8` RGB images."""

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], size: int) -> None:
        if _UNAVAILABLE is not None:
            raise RenderError(f"cannot render offscreen: {_UNAVAILABLE}; {INSTALL_HINT}")
        try:
            self._r = mujoco.Renderer(model, height=size, width=size)
        except Exception as e:  # the GL stack fails in many ways; all mean the same to a user
            raise RenderError(
                f"offscreen rendering with MUJOCO_GL={BACKEND} failed ({type(e).__name__}: "
                f"{str(e).splitlines()[0] if str(e) else ''}); {INSTALL_HINT}"
            ) from None
        # Free the GL context before interpreter teardown (mujoco's __del__ then fails noisily).
        self._finalizer = weakref.finalize(self, self._r.close)
        self._cams = {c: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, c) for c in cameras}
        self.cameras = cameras

    def render(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        """One frame per camera name: `(H, W, 3) uint8` RGB."""
        out = {}
        for name, cid in self._cams.items():
            self._r.update_scene(data, camera=cid)
            out[name] = self._r.render()
        return out

    def close(self) -> None:
        self._finalizer()
