"""Deterministic synthetic episodes for exporter tests: every array has the contract's shape and dtype and
values that differ per frame, camera and pixel, so a reader that mixes up frames, cameras or channels fails."""

from __future__ import annotations

import numpy as np

from vrx_replay.episode import CameraFrames, CameraIntrinsics, EpisodeData

ARM_JOINTS = tuple(f"joint{i}" for i in range(1, 8))


def synthetic_episode(
    n_frames: int = 12,
    fps: float = 30.0,
    cameras: tuple[str, ...] = ("front",),
    size: tuple[int, int] = (64, 48),
    success: bool = True,
    seed: int = 0,
    episode_id: str = "",
    modalities: tuple[str, ...] = ("rgb", "depth", "segmentation"),
) -> EpisodeData:
    rng = np.random.default_rng(seed)
    width, height = size
    t = np.arange(n_frames, dtype=np.float64) / fps
    state = rng.uniform(-1.0, 1.0, (n_frames, 8)).astype(np.float32)
    state[:, 7] = np.linspace(1.0, 0.0, n_frames, dtype=np.float32)
    action = (state + rng.normal(0.0, 0.01, state.shape)).astype(np.float32)
    bodies = ("link0", "link1", "hand", "cube")
    body_pose = np.zeros((n_frames, len(bodies), 7))
    body_pose[..., :3] = rng.uniform(-0.5, 0.5, (n_frames, len(bodies), 3))
    quat = rng.normal(size=(n_frames, len(bodies), 4))
    body_pose[..., 3:] = quat / np.linalg.norm(quat, axis=-1, keepdims=True)
    joints = (*ARM_JOINTS, "finger_joint1", "finger_joint2")
    success_from = n_frames * 3 // 4 if success else n_frames
    reward = (np.arange(n_frames) >= success_from).astype(np.float32)
    frames: dict[str, CameraFrames] = {}
    for index, name in enumerate(cameras):
        f = 0.5 * height / np.tan(np.deg2rad(45.0) / 2)
        yy, xx = np.mgrid[0:height, 0:width]
        rgb = depth = seg = None
        if "rgb" in modalities:
            rgb = np.empty((n_frames, height, width, 3), dtype=np.uint8)
            for k in range(n_frames):
                rgb[k, ..., 0] = (xx * 4 + k * 7) % 256
                rgb[k, ..., 1] = (yy * 4 + index * 50) % 256
                rgb[k, ..., 2] = (xx + yy + k * 13) % 256
        if "depth" in modalities:
            depth = (0.5 + 0.001 * (xx[None] + yy[None]) + 0.01 * np.arange(n_frames)[:, None, None]).astype(np.float32)
            depth[:, 0, 0] = 0.0  # nothing hit
        if "segmentation" in modalities:
            seg = np.broadcast_to(((xx // 8) + (yy // 8)).astype(np.int32) - 1, (n_frames, height, width)).copy()
        cq = rng.normal(size=(n_frames, 4))
        frames[name] = CameraFrames(
            name=name,
            intrinsics=CameraIntrinsics(width, height, float(f), float(f), width / 2, height / 2, 0.01, 10.0),
            position=rng.uniform(-1.0, 1.0, (n_frames, 3)),
            quaternion=cq / np.linalg.norm(cq, axis=-1, keepdims=True),
            rgb=rgb,
            depth=depth,
            segmentation=seg,
        )
    return EpisodeData(
        episode_id=episode_id or f"synthetic-{seed:04d}",
        campaign_id="synthetic",
        operator_id=f"operator-{seed % 3}",
        robot="panda",
        task="stack",
        instruction="stack the cube on top of the tower",
        control_mode="controller",
        seed=seed,
        success=success,
        interrupted=False,
        fps=fps,
        source_hz=100,
        timestamps=t,
        source_ticks=np.round(t * 100).astype(np.int64),
        state=state,
        action=action,
        state_names=(*ARM_JOINTS, "gripper"),
        qpos=rng.normal(size=(n_frames, 16)),
        qvel=rng.normal(size=(n_frames, 15)),
        phase=np.minimum(np.arange(n_frames, dtype=np.int32) // 4, 3),
        reward=reward,
        ee_pose=body_pose[:, 2, :].copy(),
        body_names=bodies,
        body_pose=body_pose,
        joint_names=joints,
        joint_position=rng.normal(size=(n_frames, len(joints))),
        joint_velocity=rng.normal(size=(n_frames, len(joints))),
        model_xml="<mujoco model='synthetic'/>",
        header={"episode_id": episode_id or f"synthetic-{seed:04d}", "robot": "panda", "task": "stack"},
        cameras=frames,
    )
