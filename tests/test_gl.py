"""The GL backend is chosen right whatever is imported first (EGL by default, OSMesa when
EGL has no device, the project's one-line error when the backend cannot work): each case
in a fresh interpreter, rendering a real frame through dm_control and through MuJoCo.
(With a broken ``MUJOCO_GL`` set by the user and dm_control imported first, dm_control's
own import fails before any of this package runs.)"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

FIRST = {
    "dm_control": "from dm_control import suite as dm_suite",
    "gymnasium": "import gymnasium, tracking.interfaces.gym",
    "mujoco": "import mujoco",
    "tracking": "import tracking.plants.world",
}

SCRIPT = """
import os
try:
    {first}
    from tracking.plants._mujoco import BACKEND
    from tracking.interfaces import suite
    from tracking.plants._mujoco import mujoco
    env = suite.load("diffdrive", "circle")
    env.reset()
    a = env.physics.render(height=48, width=64, camera_id="top")
    renderer = mujoco.Renderer(env.physics.model.ptr, height=48, width=64)
    renderer.update_scene(env.physics.data.ptr, camera="top")
    b = renderer.render()
    renderer.close()
    env.physics.free()
    print("FRAMES", BACKEND, os.environ["MUJOCO_GL"], a.shape, b.shape, a.std() > 5, b.std() > 5)
except Exception as exc:
    if type(exc).__name__ != "GLError":
        raise
    print("GLERROR", exc)
"""


def run_first(first: str, **env_changes: str | None) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop("PYOPENGL_PLATFORM", None)  # set in this process by the EGL context of the tests
    for key, value in env_changes.items():
        if value is None:
            env.pop(key, None)
        else:
            env[key] = value
    return subprocess.run([sys.executable, "-c", SCRIPT.format(first=FIRST[first])],
                          capture_output=True, text=True, timeout=120, cwd=ROOT, env=env)


@pytest.mark.parametrize("first", list(FIRST))
def test_egl_is_chosen_and_renders_whatever_is_imported_first(first):
    out = run_first(first, MUJOCO_GL=None)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split("\n")[0] == "FRAMES egl egl (48, 64, 3) (48, 64, 3) True True"


def test_without_an_egl_device_osmesa_is_the_fallback():
    from tracking.plants._mujoco import osmesa_loads

    out = run_first("dm_control", MUJOCO_GL=None, __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent")
    line = out.stdout.split("\n")[0]
    if osmesa_loads():  # .ci/run installs libosmesa6
        assert line == "FRAMES osmesa osmesa (48, 64, 3) (48, 64, 3) True True", out.stderr
    else:
        assert line.startswith("GLERROR no working OpenGL backend"), out.stderr


@pytest.mark.parametrize("first", ["gymnasium", "tracking"])
def test_a_backend_that_cannot_work_is_the_one_line_error(first):
    out = run_first(first, MUJOCO_GL="egl", __EGL_VENDOR_LIBRARY_FILENAMES="/nonexistent")
    lines = out.stdout.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        "GLERROR no working OpenGL backend for MuJoCo with MUJOCO_GL='egl' ("), out.stderr
    assert "MUJOCO_GL=osmesa (Debian: apt-get install libosmesa6)" in lines[0]
