"""A recorded trajectory turned into what the dashboard's 3D replay needs: the model's visible geometry once,
and the world pose of every drawn body per frame, subsampled from the 100 Hz recording to a replay rate.

Poses come from kinematics on the recorded states (physics off), as in ``vrx_sim.replay``: exactly the poses
of the session. Numbers are rounded to what a browser can show (0.01 mm, 1e-5 of a quaternion unit), which
keeps the JSON small.
"""

from __future__ import annotations

from typing import Any, Final

import mujoco
import numpy as np

from vrx.v1 import episode_pb2
from vrx_api.dashboard.geometry import ModelGeometry, model_geometry
from vrx_api.dashboard.schemas import SceneEvent, SceneGeom, SceneMesh, SceneOut
from vrx_sim.recording import Trajectory

DEFAULT_HZ: Final = 20
POSE_DECIMALS: Final = 5
VERTEX_DECIMALS: Final = 4
_NOISY_EVENTS: Final = frozenset((episode_pb2.EVENT_KIND_INPUT_REJECTED, episode_pb2.EVENT_KIND_CLUTCH))


def frame_rows(ticks: np.ndarray[Any, np.dtype[Any]], tick_hz: int, hz: float) -> np.ndarray[Any, np.dtype[np.int64]]:
    """Rows of the recording shown at `hz`: every (tick_hz / hz)-th tick, and always the last one (the
    outcome's pose)."""
    n = int(ticks.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    step = max(1, round(tick_hz / hz))
    rows = np.arange(0, n, step, dtype=np.int64)
    if rows[-1] != n - 1:
        rows = np.append(rows, n - 1)
    return rows


def body_poses(
    traj: Trajectory, model: mujoco.MjModel, bodies: list[int], rows: np.ndarray[Any, np.dtype[np.int64]]
) -> np.ndarray[Any, np.dtype[np.float64]]:
    """(frames, bodies, 7): position and (w, x, y, z) orientation of each body in the world, per row."""
    data = mujoco.MjData(model)
    out = np.empty((rows.shape[0], len(bodies), 7), dtype=np.float64)
    nmocap = model.nmocap
    for i, row in enumerate(rows):
        data.qpos[:] = traj.qpos[row]
        if nmocap:
            data.mocap_pos[:] = traj.mocap_pos[row].reshape(nmocap, 3)
            data.mocap_quat[:] = traj.mocap_quat[row].reshape(nmocap, 4)
        mujoco.mj_kinematics(model, data)
        out[i, :, :3] = data.xpos[bodies]
        out[i, :, 3:] = data.xquat[bodies]
    return out


def _rounded(values: Any, decimals: int) -> list[float]:
    return [float(v) for v in np.round(np.asarray(values, dtype=np.float64), decimals).reshape(-1)]


def _geoms(geometry: ModelGeometry, moving: list[int]) -> list[SceneGeom]:
    index = {body: i for i, body in enumerate(moving)}
    return [
        SceneGeom(
            body=index.get(g.body, -1),
            kind=g.kind,
            size=_rounded(g.size, VERTEX_DECIMALS + 1),
            pos=_rounded(g.pos, POSE_DECIMALS),
            quat=_rounded(g.quat, POSE_DECIMALS),
            rgba=_rounded(g.rgba, 3),
            mesh=g.mesh,
        )
        for g in geometry.geoms
    ]


def _events(traj: Trajectory) -> list[SceneEvent]:
    start = float(traj.time[0]) if len(traj) else 0.0
    return [
        SceneEvent(
            time_s=round(float(e.time) - start, 3),
            kind=episode_pb2.EventKind.Name(e.kind).removeprefix("EVENT_KIND_").lower(),
            detail=e.detail,
        )
        for e in traj.events
        if e.kind not in _NOISY_EVENTS
    ]


def build_scene(
    trajectory_id: str,
    traj: Trajectory,
    model: mujoco.MjModel,
    hz: float = DEFAULT_HZ,
    geometry: ModelGeometry | None = None,
) -> SceneOut:
    """The scene of `traj` (whose compiled model is `model`) at `hz` frames per second; `geometry` may be
    passed in when already derived from the same model (it depends on the model only)."""
    geometry = geometry or model_geometry(model)
    moving = [b for b in geometry.bodies if b != 0]
    tick_hz = traj.header.tick_hz
    rows = frame_rows(traj.tick, tick_hz, hz)
    poses = body_poses(traj, model, moving, rows)
    ticks = traj.tick.astype(np.float64)
    statuses = traj.statuses
    phase = [statuses[r].phase_name if r < len(statuses) else "" for r in rows]
    grasped = [bool(statuses[r].grasped) if r < len(statuses) else False for r in rows]
    names = [mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}" for b in moving]
    return SceneOut(
        trajectory_id=trajectory_id,
        task=traj.header.task,
        hz=float(tick_hz) / max(1, round(tick_hz / hz)),
        tick_hz=tick_hz,
        frames=int(rows.shape[0]),
        time_s=_rounded((ticks[rows] - ticks[0]) / tick_hz, 3),
        bodies=names,
        geoms=_geoms(geometry, moving),
        meshes=[
            SceneMesh(vertices=_rounded(m.vertices, VERTEX_DECIMALS), faces=[int(f) for f in m.faces.reshape(-1)])
            for m in geometry.meshes
        ],
        poses=_rounded(poses, POSE_DECIMALS),
        phase=phase,
        grasped=grasped,
        events=_events(traj),
        triangles=sum(m.triangles for m in geometry.meshes),
        source_triangles=geometry.source_triangles,
    )
