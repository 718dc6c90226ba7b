"""The one place that imports MuJoCo: picks the offscreen GL backend and turns a broken one
into one clear line.

``mujoco`` reads ``MUJOCO_GL`` when it is first imported, and with a backend that cannot
load (``osmesa`` without libOSMesa, a misspelt value) the import itself fails. Modules of
this package import ``mujoco`` from here, so ``MUJOCO_GL`` defaults to ``egl`` (headless,
works with Mesa on a CPU and with NVIDIA drivers) and a failure names the fix.
"""

from __future__ import annotations

import os

from tracking.errors import UserError

os.environ.setdefault("MUJOCO_GL", "egl")

GL_BACKENDS = {"egl": "libegl1 libgl1-mesa-dri", "osmesa": "libosmesa6"}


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


try:
    import mujoco
except ImportError:
    raise
except Exception as exc:  # mujoco raises RuntimeError/AttributeError for a broken backend
    raise GLError(gl_help(f"{type(exc).__name__}: {exc}")) from None

__all__ = ["GLError", "gl_help", "mujoco"]
