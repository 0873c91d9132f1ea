"""Replay of recorded trajectories: kinematic (physics off) and, as a stronger check, re-simulation.

Kinematic replay sets each recorded state and runs forward kinematics only: body poses come out exactly as
they were in the session, bit for bit, because the model is the very compiled model the trajectory carries.
Re-simulation steps the physics again from the first recorded state with the recorded controls: MuJoCo is
deterministic, so on the same build it reproduces every recorded state exactly.
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import mujoco
import numpy as np

from vrx_sim.recording import Trajectory
from vrx_sim.world import model_from_mjb


@dataclass(frozen=True)
class Divergence:
    tick: int
    field: str
    max_abs_error: float


def replay_model(traj: Trajectory) -> mujoco.MjModel:
    if not traj.model_mjb:
        raise ValueError("the trajectory carries no model (truncated before its attachments)")
    return model_from_mjb(traj.model_mjb)


def kinematic_frames(traj: Trajectory, model: mujoco.MjModel | None = None) -> Iterator[tuple[int, mujoco.MjData]]:
    """Yield (row, data) for each recorded tick with data's kinematics computed from the recorded state."""
    model = model or replay_model(traj)
    data = mujoco.MjData(model)
    nmocap = model.nmocap
    for row in range(len(traj.tick)):
        data.qpos[:] = traj.qpos[row]
        if nmocap:
            data.mocap_pos[:] = traj.mocap_pos[row].reshape(nmocap, 3)
            data.mocap_quat[:] = traj.mocap_quat[row].reshape(nmocap, 4)
        mujoco.mj_kinematics(model, data)
        yield row, data


def resimulate(traj: Trajectory, model: mujoco.MjModel | None = None) -> Divergence | None:
    """Step the physics from the first recorded state with the recorded controls; the first state that differs
    from the recording (bitwise), or None if every one matches."""
    model = model or replay_model(traj)
    data = mujoco.MjData(model)
    substeps = traj.header.substeps
    data.qpos[:] = traj.qpos[0]
    data.qvel[:] = traj.qvel[0]
    data.act[:] = traj.act[0]
    data.time = traj.time[0]
    if model.nmocap:
        data.mocap_pos[:] = traj.mocap_pos[0].reshape(-1, 3)
        data.mocap_quat[:] = traj.mocap_quat[0].reshape(-1, 4)
    mujoco.mj_forward(model, data)
    for row in range(1, len(traj.tick)):
        data.ctrl[:] = traj.ctrl[row]
        mujoco.mj_step(model, data, substeps)
        for name in ("qpos", "qvel"):
            recorded = getattr(traj, name)[row]
            now = getattr(data, name)
            if not np.array_equal(now, recorded):
                return Divergence(int(traj.tick[row]), name, float(np.abs(now - recorded).max()))
    return None
