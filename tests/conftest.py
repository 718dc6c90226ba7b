"""Test setup: headless rendering with EGL unless the environment picks a backend."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
