"""Headless offscreen rendering of a model's named cameras.

The OpenGL backend is chosen before mujoco is first imported (`sim.gl`, run by `import
sim`): `MUJOCO_GL` when the user set
it, else EGL (Mesa's software EGL on CPU machines, the NVIDIA driver on GPU ones) when libEGL
is present, else OSMesa. Without a usable library, mujoco is loaded with OpenGL disabled
(`MUJOCO_GL=disable`), so `import sim`, the task registry and stepping physics still work;
only rendering raises `RenderError`, which says which Debian packages to install.
"""

from __future__ import annotations

import weakref

import mujoco  # after sim/__init__ chose the GL backend (sim.gl), as it must be
import numpy as np

from data_schemas.errors import BppError
from sim.gl import BACKEND, INSTALL_HINT, choose_backend
from sim.gl import UNAVAILABLE as _UNAVAILABLE

__all__ = ["BACKEND", "INSTALL_HINT", "CameraRenderer", "RenderError", "choose_backend"]


class RenderError(BppError):
    """No OpenGL backend could render offscreen."""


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
