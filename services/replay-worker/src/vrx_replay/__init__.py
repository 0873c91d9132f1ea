"""Replay worker: kinematic replay of trajectories into RGB, depth and segmentation from any cameras, written by
one exporter per dataset format (LeRobot v3, RLDS, robomimic HDF5, ROS 2 bag), queued with Celery."""

import os

# Renders headless by default (EGL: Mesa on the CPU, the driver on a GPU); MuJoCo reads this at its first import.
os.environ.setdefault("MUJOCO_GL", "egl")
