"""Choosing a renderer backend for `panovine.sim.render`'s scenes: moderngl on EGL, or the numpy ray caster."""

from __future__ import annotations

import logging

from panovine.sim.render import Renderer

log = logging.getLogger(__name__)

BACKENDS = ("auto", "gl", "numpy")

_gl_failure_logged = False


def make_renderer(height: int, width: int, backend: str = "auto", near: float = 0.02, far: float = 20.0) -> Renderer:
    """A renderer for views of height x width pixels (96x96 for learning, 320x240 for looking).
    backend: "gl", "numpy", or "auto" (GL when a context can be made, else numpy; logged once)."""
    global _gl_failure_logged
    if backend not in BACKENDS:
        raise ValueError(f"render backend must be one of {BACKENDS}, got {backend!r}")
    if backend in ("gl", "auto"):
        try:
            from panovine.sim.render_gl import GLRenderer

            return GLRenderer(height, width, near, far)
        except Exception as err:  # any failure to get a GL context means: no GL here
            if backend == "gl":
                raise RuntimeError(f"cannot create an OpenGL (EGL) context: {err}") from err
            if not _gl_failure_logged:
                log.warning("OpenGL (EGL) unavailable (%s); rendering with the numpy ray caster", err)
                _gl_failure_logged = True
    from panovine.sim.render_numpy import NumpyRenderer

    return NumpyRenderer(height, width, near, far)
