"""The contract between replay and the exporters: one replayed episode, resampled to the output rate.

Replay (``vrx_replay.pipeline``) turns a trajectory into an ``EpisodeData``; every exporter consumes only this.
Arrays have one row per output frame (``fps``, e.g. 30 Hz video from a 100 Hz trajectory: the frame at time t is
the recorded tick nearest to t, never interpolated, so every exported state is one that was simulated).

Conventions (all exporters follow them, so datasets in different formats agree):
- ``state``: the policy's observation of the robot, 7 arm joint angles (rad) + 1 gripper opening in [0, 1]
  (0 closed, 1 open), float32, shape (T, 8) for the Panda; generally (T, n_arm + 1).
- ``action``: the commanded target of the same layout for that frame (the actuator targets applied during the
  tick), float32 (T, 8).
- ``rgb`` uint8 (T, H, W, 3); ``depth`` float32 metres (T, H, W), 0 where nothing was hit (beyond the far plane);
  ``segmentation`` int32 (T, H, W) of MuJoCo geom ids, -1 for background.
- Camera extrinsics are camera-to-world poses in MuJoCo's camera convention (looking down -z, y up); exporters
  that need the optical convention (ROS: z forward, y down) convert with ``optical_from_mujoco``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

Float32 = np.ndarray[Any, np.dtype[np.float32]]
Float64 = np.ndarray[Any, np.dtype[np.float64]]
UInt8 = np.ndarray[Any, np.dtype[np.uint8]]
Int32 = np.ndarray[Any, np.dtype[np.int32]]

MODALITIES = ("rgb", "depth", "segmentation")


@dataclass(frozen=True)
class CameraIntrinsics:
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    near: float
    far: float

    def matrix(self) -> Float64:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class CameraFrames:
    """Everything rendered from one camera. A modality that was not requested is None."""

    name: str
    intrinsics: CameraIntrinsics
    position: Float64  # (T, 3) camera origin in the world
    quaternion: Float64  # (T, 4) w, x, y, z: camera-to-world rotation, MuJoCo camera convention
    rgb: UInt8 | None = None
    depth: Float32 | None = None
    segmentation: Int32 | None = None


@dataclass(frozen=True)
class EpisodeData:
    """One episode, replayed and resampled: what every exporter writes."""

    episode_id: str
    campaign_id: str
    operator_id: str
    robot: str
    task: str
    instruction: str  # natural-language task string ("stack the red cube on the tower")
    control_mode: str
    seed: int
    success: bool
    interrupted: bool
    fps: float
    source_hz: int
    timestamps: Float64  # (T,) seconds from the episode start
    source_ticks: np.ndarray[Any, np.dtype[np.int64]]  # (T,) the recorded tick each frame comes from
    state: Float32  # (T, n_arm + 1)
    action: Float32  # (T, n_arm + 1)
    state_names: tuple[str, ...]  # n_arm joint names + "gripper"
    qpos: Float64  # (T, nq) full scene state (robomimic "states" = concat(time, qpos, qvel))
    qvel: Float64  # (T, nv)
    phase: np.ndarray[Any, np.dtype[np.int32]]  # (T,) task phase
    reward: Float32  # (T,) 1.0 from the first successful frame on, else 0.0
    ee_pose: Float64  # (T, 7) end-effector (TCP site) position + quaternion w, x, y, z in the world
    body_names: tuple[str, ...]  # bodies whose poses are published (tf): robot links and task objects
    body_pose: Float64  # (T, n_bodies, 7) world poses (position + quaternion w, x, y, z)
    joint_names: tuple[str, ...]  # all hinge/slide joints of the robot, for JointState
    joint_position: Float64  # (T, n_joints)
    joint_velocity: Float64  # (T, n_joints)
    model_xml: str  # MjSpec.to_xml of the scene (robomimic model_file)
    header: dict[str, Any]  # the trajectory's EpisodeHeader as a dict (episode metadata)
    cameras: dict[str, CameraFrames] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.timestamps.shape[0])

    def metadata(self, split: str) -> dict[str, Any]:
        """What every exporter records of the episode next to its data (scalars only)."""
        return {
            "episode_id": self.episode_id,
            "campaign_id": self.campaign_id,
            "operator_id": self.operator_id,
            "robot": self.robot,
            "task": self.task,
            "instruction": self.instruction,
            "control_mode": self.control_mode,
            "seed": self.seed,
            "success": self.success,
            "interrupted": self.interrupted,
            "fps": self.fps,
            "source_hz": self.source_hz,
            "split": split,
        }

    @property
    def duration_s(self) -> float:
        return float(self.timestamps[-1]) if len(self) else 0.0


def optical_from_mujoco(quaternion: Float64) -> Float64:
    """Rotate camera-to-world quaternions (w, x, y, z; ..., 4) from MuJoCo's camera frame (-z forward, y up) to
    the optical frame of ROS and OpenCV (z forward, y down): a half turn about the camera's x axis."""
    q = np.asarray(quaternion, dtype=np.float64)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    # q * (0, 1, 0, 0)
    return np.stack([-x, w, -z, y], axis=-1)
