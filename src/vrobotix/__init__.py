"""VRobotix: crowd teleoperation of simulated robots, turned into datasets and policies."""

import os

# Headless rendering (replay, exports) on machines without a display: EGL (Mesa on the CPU, the driver's on a
# GPU). MuJoCo reads this when it is first imported, so it is set before anything imports mujoco.
os.environ.setdefault("MUJOCO_GL", "egl")
