"""On-demand rendering of a LIBERO scene with named render profiles.

Robosuite renders every camera after every step; on a CPU that is almost all of the cost. Here the
env steps physics only and a `SceneRenderer` (a `mujoco.Renderer` on the same model/data) renders a
camera when asked. `mujoco.Renderer` returns upright images, the library's convention.

A render profile fixes the visual quality settings the GL context is built with. Training and
evaluation must use the same profile, so datasets record its name.
"""

from __future__ import annotations

import atexit
import os
import time
import weakref
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class RenderProfile:
    name: str
    offsamples: int  # multi-sample anti-aliasing samples of the offscreen buffer
    shadowsize: int  # shadow map side in texels (0 disables shadows)
    reflection: bool = True  # reflective materials (LIBERO's table, floor) render the scene twice


RENDER_PROFILES = {
    # LIBERO's own scene settings (what upstream datasets and evaluations are rendered with).
    "libero": RenderProfile("libero", offsamples=4, shadowsize=4096),
    # About 3-4x cheaper on a software GL renderer (llvmpipe): no MSAA and no reflections, which
    # cost ~2x each there; a small shadow map for scenes whose lights cast shadows.
    "fast": RenderProfile("fast", offsamples=0, shadowsize=1024, reflection=False),
}


def get_profile(name: str) -> RenderProfile:
    if name not in RENDER_PROFILES:
        raise ValueError(
            f"unknown render profile {name!r}; expected one of {', '.join(RENDER_PROFILES)}"
        )
    return RENDER_PROFILES[name]


_GL_ERROR_WORDS = ("egl", "glx", "glfw", "osmesa", "opengl", "framebuffer", "display", "gl context")


def is_gl_error(err: BaseException) -> bool:
    """Errors that come from the GL/EGL stack (worth a retry), not from bad arguments."""
    text = f"{type(err).__module__}.{type(err).__name__}: {err}".lower()
    return any(word in text for word in _GL_ERROR_WORDS)


def retry_gl[T](create: Callable[[], T], what: str, attempts: int = 3, delay_s: float = 1.0) -> T:
    """Call `create`, retrying when it fails with a GL/EGL error (e.g. a transient frame-buffer or
    display failure in a fresh worker); other errors propagate at once."""
    last: BaseException | None = None
    for attempt in range(attempts):
        try:
            return create()
        except Exception as err:
            if not is_gl_error(err):
                raise
            last = err
            if attempt + 1 < attempts:
                time.sleep(delay_s * (attempt + 1))
    raise RuntimeError(
        f"could not create {what} after {attempts} attempts: GL/EGL error "
        f"(MUJOCO_GL={os.environ.get('MUJOCO_GL')!r}; headless machines need MUJOCO_GL=egl "
        f"or osmesa): {last}"
    ) from last


_LIVE_RENDERERS: weakref.WeakSet = weakref.WeakSet()
_exit_hook_registered = False


def _close_live_renderers() -> None:
    # Free GL contexts while the EGL bindings still exist (their __del__ fails at interpreter exit).
    for renderer in list(_LIVE_RENDERERS):
        renderer.close()


def _register_exit_hook() -> None:
    # Registered after mujoco's own atexit eglTerminate (made with the first GL context), so that
    # it runs before it (atexit is last-in, first-out).
    global _exit_hook_registered
    if not _exit_hook_registered:
        atexit.register(_close_live_renderers)
        _exit_hook_registered = True


class SceneRenderer:
    """Renders named cameras of a MuJoCo model at one resolution with one render profile."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, profile: str = "libero"):
        self.profile = get_profile(profile)
        self.height, self.width = int(height), int(width)
        # Quality settings are read when the GL context is made, so set them first.
        model.vis.quality.offsamples = self.profile.offsamples
        model.vis.quality.shadowsize = self.profile.shadowsize
        model.vis.global_.offwidth = max(model.vis.global_.offwidth, self.width)
        model.vis.global_.offheight = max(model.vis.global_.offheight, self.height)
        self.model = model
        self._renderer = retry_gl(
            lambda: mujoco.Renderer(model, self.height, self.width), "a MuJoCo offscreen renderer"
        )
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(
            self.profile.reflection
        )
        # Like robosuite: visual meshes (group 1) on, collision meshes (group 0) off.
        self._option = mujoco.MjvOption()
        self._option.geomgroup[0] = 0
        self._option.geomgroup[1] = 1
        self._mode = "rgb"
        _LIVE_RENDERERS.add(self)
        _register_exit_hook()

    def _set_mode(self, mode: str) -> None:
        """One of "rgb", "segmentation", "depth"."""
        if mode == self._mode:
            return
        self._renderer.disable_segmentation_rendering()
        self._renderer.disable_depth_rendering()
        if mode == "segmentation":
            self._renderer.enable_segmentation_rendering()
        elif mode == "depth":
            self._renderer.enable_depth_rendering()
        self._mode = mode

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(H, W, 3) uint8 upright RGB image of `camera` at the current state of `data`."""
        self._set_mode("rgb")
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        return self._renderer.render()

    def segmentation(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(H, W, 2) int32 upright: channel 0 object id, channel 1 mjtObj type (-1 background)."""
        self._set_mode("segmentation")
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        return self._renderer.render()

    def depth(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """(H, W) float32 upright depth in metres along the optical axis (as `Projection.depth`)."""
        self._set_mode("depth")
        self._renderer.update_scene(data, camera=camera, scene_option=self._option)
        return self._renderer.render()

    def close(self) -> None:
        renderer, self._renderer = self._renderer, None
        if renderer is None:
            return
        try:
            renderer.close()
        except Exception:
            # The EGL display is already gone (another library terminated it at exit): nothing
            # is left to free, so drop the handles instead of failing again in __del__.
            renderer._mjr_context = None
            renderer._gl_context = None
