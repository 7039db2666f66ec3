"""Headless offscreen rendering of a model's named cameras.

The OpenGL backend is chosen before mujoco is first imported: `MUJOCO_GL` when the user set
it, else EGL (Mesa's software EGL on CPU machines, the NVIDIA driver on GPU ones) when libEGL
is present, else OSMesa. If no backend can create a context, `RenderError` says which Debian
packages to install.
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


class RenderError(BppError):
    """No OpenGL backend could render offscreen."""


def choose_backend() -> str:
    """Set `MUJOCO_GL` (and `PYOPENGL_PLATFORM`) if unset; returns the backend name."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not backend:
        if ctypes.util.find_library("EGL"):
            backend = "egl"
        elif ctypes.util.find_library("OSMesa"):
            backend = "osmesa"
        else:
            raise RenderError(f"no OpenGL library for headless rendering found; {INSTALL_HINT}")
        os.environ["MUJOCO_GL"] = backend
    if backend in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", backend)
    return backend


BACKEND = choose_backend()

import mujoco  # noqa: E402 - the backend must be chosen before mujoco loads its GL context
import numpy as np  # noqa: E402


class CameraRenderer:
    """Renders `cameras` of `model` as `(size, size, 3) uint8` RGB images."""

    def __init__(self, model: mujoco.MjModel, cameras: tuple[str, ...], size: int) -> None:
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
