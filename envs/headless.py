"""Headless OpenGL for MuJoCo's renderer.

MuJoCo's Python bindings pick their OpenGL backend from `MUJOCO_GL` once, when `mujoco` is
first imported. Without a display the default (GLFW) cannot create a context, and creating a
renderer anyway ends in a fatal C error that can abort the whole process. So: choose EGL
before mujoco loads (`prefer_headless`), and refuse with a message that names the fix when a
process already loaded mujoco with a backend that cannot work here (`make_renderer`).
Nothing here runs at import: callers (the CLI, tests) call `prefer_headless()` first.
"""

from __future__ import annotations

import os
import sys


HEADLESS_BACKENDS = ("egl", "osmesa")


class EnvironmentProblem(RuntimeError):
    """The machine cannot do what was asked (no OpenGL, no device): the message names the fix.

    Defined here (envs imports none of the other folders); radar_mjx.errors re-exports it."""


def _no_display() -> bool:
    return sys.platform.startswith("linux") and not os.environ.get("DISPLAY") \
        and not os.environ.get("WAYLAND_DISPLAY")


def prefer_headless() -> None:
    """Set MUJOCO_GL=egl if nothing chose a backend, there is no display and mujoco is not loaded."""
    if "mujoco" not in sys.modules and "MUJOCO_GL" not in os.environ and _no_display():
        os.environ["MUJOCO_GL"] = "egl"


def active_backend() -> str:
    """The backend mujoco loaded ('egl', 'osmesa', 'glfw', ...); '' if mujoco is not imported."""
    if "mujoco" not in sys.modules:
        return ""
    for name in ("mujoco.rendering.classic.gl_context", "mujoco.gl_context"):
        mod = sys.modules.get(name)
        if mod is not None:
            ctx = getattr(mod, "GLContext", None)
            if ctx is not None:
                return ctx.__module__.rsplit(".", 1)[-1]
            return (getattr(mod, "_MUJOCO_GL", "") or "glfw").lower()
    return (os.environ.get("MUJOCO_GL", "") or "glfw").lower()


def make_renderer(model, height: int, width: int):
    """A `mujoco.Renderer` for model at height x width pixels, or EnvironmentProblem (a RuntimeError) saying why not."""
    import mujoco

    backend = active_backend() or "glfw"
    if backend not in HEADLESS_BACKENDS and _no_display():
        raise EnvironmentProblem(
            f"cannot render: mujoco was loaded with the {backend!r} OpenGL backend and there is no "
            "display; set MUJOCO_GL=egl (or osmesa) before mujoco is first imported, "
            "e.g. `MUJOCO_GL=egl radar-mjx render ...`")
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:   # driver missing, context refused: name the backend that failed
        raise EnvironmentProblem(f"cannot render with MUJOCO_GL={backend}: {e}") from None
