"""Small rotation helpers on (w, x, y, z) quaternions and 3x3 matrices, shared by mappings and operators."""

from __future__ import annotations

import mujoco
import numpy as np

from vrx.v1 import common_pb2


def quat_to_mat(q: np.ndarray | list[float]) -> np.ndarray:
    m = np.zeros(9)
    mujoco.mju_quat2Mat(m, np.asarray(q, dtype=float))
    return m.reshape(3, 3)


def mat_to_quat(m: np.ndarray) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(m, dtype=float).reshape(9))
    return q


def set_pose(pose: common_pb2.Pose, pos: np.ndarray, quat: np.ndarray) -> None:
    p, o = pose.position, pose.orientation
    p.x, p.y, p.z = np.asarray(pos, dtype=float).tolist()
    o.w, o.x, o.y, o.z = np.asarray(quat, dtype=float).tolist()


def axis_angle_mat(axis: np.ndarray, angle: float) -> np.ndarray:
    q = np.zeros(4)
    mujoco.mju_axisAngle2Quat(q, np.asarray(axis, dtype=float), angle)
    return quat_to_mat(q)
