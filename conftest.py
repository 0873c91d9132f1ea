"""Test-wide setup: headless rendering for every test (MuJoCo reads MUJOCO_GL at its first import)."""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
