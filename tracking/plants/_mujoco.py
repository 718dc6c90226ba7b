"""The one place that imports MuJoCo: picks the offscreen GL backend, whatever was imported
first, and turns a broken one into one clear line.

The choice, made once when this module is first imported:

* ``MUJOCO_GL`` set by the user: that backend, as given.
* unset: ``egl`` (headless; Mesa on a CPU or NVIDIA drivers) when libEGL lists a device,
  else ``osmesa`` (software) when libOSMesa loads, else ``egl`` (rendering then fails with
  the one-line error of :func:`gl_help`). It is written to ``MUJOCO_GL`` for what is
  imported later.

``mujoco`` and dm_control each read ``MUJOCO_GL`` when first imported; without it,
``mujoco`` binds GLFW and dm_control tries GLFW first, which fails without a display. So
when either was imported before this module with ``MUJOCO_GL`` unset, its GL context class
is switched to the chosen backend here (:func:`_adopt`). With a backend that cannot load
(``osmesa`` without libOSMesa, a misspelt value), importing ``mujoco`` fails, and the
failure names the fix.
"""

from __future__ import annotations

import ctypes
import os
import sys

from tracking.core.errors import UserError

GL_BACKENDS = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}
_OSMESA_LIBS = ("libOSMesa.so.8", "libOSMesa.so.6", "libOSMesa.so")
_EGL_PLATFORM_DEVICE = 0x313F


def egl_devices() -> int:
    """How many EGL devices libEGL lists (0 when libEGL or its device extension is
    missing): a cheap test that headless EGL can work, without loading PyOpenGL."""
    try:
        egl = ctypes.CDLL("libEGL.so.1")
        proc = egl.eglGetProcAddress
        proc.restype, proc.argtypes = ctypes.c_void_p, [ctypes.c_char_p]
        address = proc(b"eglQueryDevicesEXT")
        if not address:
            return 0
        query = ctypes.CFUNCTYPE(ctypes.c_uint, ctypes.c_int, ctypes.POINTER(ctypes.c_void_p),
                                 ctypes.POINTER(ctypes.c_int))(address)
        devices, n = (ctypes.c_void_p * 16)(), ctypes.c_int(0)
        return n.value if query(16, devices, ctypes.byref(n)) else 0
    except (OSError, AttributeError):
        return 0


def osmesa_loads() -> bool:
    """libOSMesa can be loaded."""
    for name in _OSMESA_LIBS:
        try:
            ctypes.CDLL(name)
            return True
        except OSError:
            pass
    return False


def choose_backend() -> str:
    """The headless default: EGL, else OSMesa, else EGL (which then fails in one line)."""
    if egl_devices() > 0:
        return "egl"
    if osmesa_loads():
        return "osmesa"
    return "egl"


def gl_help(reason: str) -> str:
    """The one-line error for a GL backend that does not work."""
    current = os.environ.get("MUJOCO_GL", "")
    choices = " or ".join(f"MUJOCO_GL={k} (Debian: apt-get install {v})"
                          for k, v in GL_BACKENDS.items())
    reason = " ".join(str(reason).split())
    return (f"no working OpenGL backend for MuJoCo with MUJOCO_GL={current!r} ({reason}); "
            f"set {choices}")


class GLError(UserError):
    """No OpenGL backend for offscreen rendering (or for importing MuJoCo at all)."""


def _adopt(backend: str) -> None:
    """Switch ``mujoco`` and dm_control, when imported before the choice was made, to
    ``backend``'s GL context."""
    gl_context = sys.modules.get("mujoco.rendering.classic.gl_context")
    if gl_context is not None and getattr(gl_context, "_MUJOCO_GL", backend) != backend:
        try:
            if backend == "osmesa":
                from mujoco.osmesa import GLContext
            else:
                from mujoco.egl import GLContext
        except Exception:  # noqa: BLE001 - the context fails later, in one line
            GLContext = None
        if GLContext is not None:
            gl_context.GLContext = GLContext
            gl_context._MUJOCO_GL = backend
            if "mujoco" in sys.modules:
                sys.modules["mujoco"].GLContext = GLContext
    render = sys.modules.get("dm_control._render")
    if render is not None and render.BACKEND != backend:
        from dm_control._render import constants

        try:
            renderer = render._import_osmesa() if backend == "osmesa" else render._import_egl()
        except Exception:  # noqa: BLE001
            return
        render.Renderer, render.BACKEND = renderer, backend
        render.USING_GPU = backend in constants.EGL + constants.GLFW


USER_BACKEND = os.environ.get("MUJOCO_GL") or None  # what the user asked for, if anything
BACKEND = USER_BACKEND or choose_backend()
if USER_BACKEND is None:
    os.environ["MUJOCO_GL"] = BACKEND

try:
    import mujoco
except ImportError:
    raise
except Exception as exc:  # mujoco raises RuntimeError/AttributeError for a broken backend
    raise GLError(gl_help(f"{type(exc).__name__}: {exc}")) from None

if USER_BACKEND is None:
    _adopt(BACKEND)

__all__ = ["BACKEND", "GLError", "choose_backend", "gl_help", "mujoco"]
