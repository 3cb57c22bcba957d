"""Renderers that share one GL context per thread, so a new world renders its first frame fast.

``mujoco.Renderer`` makes its own GL context.  On the software rasteriser (Mesa llvmpipe under
EGL) the first ``MjrContext`` made on a fresh context costs 100-230 ms, the next ones on the
same context 4-10 ms (measured on this project's 2-core CPU), and every episode is a new world
with a new renderer: the bridge's first frame of each episode held its 10 Hz loop for
150-520 ms at 640 x 480 (benchmarks/soak.py: one late control tick at every episode start;
benchmarks/first_frame.py).

``SharedContextRenderer`` is ``mujoco.Renderer`` drawing on the calling thread's shared EGL
context (kept until exit); closing it frees only its own ``MjrContext``.  Other back ends
(``MUJOCO_GL`` osmesa, glfw), whose contexts own a framebuffer of their size, keep one context
per renderer (``make_renderer`` falls back to ``mujoco.Renderer``).

The subclass sets the attributes that ``mujoco.Renderer.__init__`` sets in the pinned mujoco
(requirements.txt); tests/unit/sim_bridge/test_world.py checks that it renders the same pixels,
labels and depth as ``mujoco.Renderer``.
"""
from __future__ import annotations

import atexit
import os
import threading

import mujoco

_LOCAL = threading.local()
_CONTEXTS: list = []            # every shared context made, freed at exit
_EXIT_HOOK: list = []


def _free_all() -> None:
    for ctx in _CONTEXTS:
        try:
            ctx.free()
        except Exception:       # EGL teardown at interpreter exit can fail harmlessly
            pass
    _CONTEXTS.clear()


def shares_contexts() -> bool:
    """True when renderers share a context (the EGL back end, which the world selects by default)."""
    return os.environ.get("MUJOCO_GL", "").lower() == "egl"


def shared_gl_context():
    """The calling thread's GL context, made on first use (a context is current in one thread)."""
    ctx = getattr(_LOCAL, "context", None)
    if ctx is None:
        from mujoco import gl_context
        ctx = gl_context.GLContext(1, 1)        # EGL: no surface, the size is not used
        _LOCAL.context = ctx
        _CONTEXTS.append(ctx)
        if not _EXIT_HOOK:      # registered after mujoco's eglTerminate, so it runs before it
            atexit.register(_free_all)
            _EXIT_HOOK.append(True)
    return ctx


class SharedContextRenderer(mujoco.Renderer):
    """``mujoco.Renderer`` on the thread's shared GL context (module docstring)."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(f"render size {width}x{height} exceeds the offscreen buffer "
                             f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        self._width, self._height, self._model = width, height, model
        # the scene holds the model's geoms (and the few the visualiser adds); mujoco's default of
        # 10000 took 38 ms to allocate here, 1000 took 16 ms
        self._scene = mujoco.MjvScene(model=model, maxgeom=max(1000, 4 * model.ngeom))
        self._scene_option = mujoco.MjvOption()
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._gl_context = shared_gl_context()
        self._gl_context.make_current()
        self._mjr_context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        self._mjr_context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._depth_rendering = False
        self._segmentation_rendering = False

    def render(self, *args, **kwargs):
        """mujoco.Renderer.render into this renderer's own offscreen framebuffer: on a shared context
        the framebuffer bound is whichever renderer made or drew last, so bind ours first."""
        if self._mjr_context is not None and self._gl_context is not None:
            self._gl_context.make_current()
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr_context)
        return super().render(*args, **kwargs)

    def close(self) -> None:
        """Free this renderer's MjrContext; the shared GL context stays for the next world."""
        mjr, ctx = getattr(self, "_mjr_context", None), getattr(self, "_gl_context", None)
        self._mjr_context = self._gl_context = None
        if mjr is not None:
            if ctx is not None:
                ctx.make_current()
            mjr.free()


def make_renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A renderer for ``model``: SharedContextRenderer under EGL, else a ``mujoco.Renderer``."""
    if shares_contexts():
        return SharedContextRenderer(model, height, width)
    return mujoco.Renderer(model, height=height, width=width)
