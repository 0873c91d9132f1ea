"""SessionState for rendering, from a session's simulation; and body poses back out of a SessionState.

Body poses are those of the state after the tick: session_state() runs mj_kinematics on the session's MjData
before reading xpos/xquat. After mj_step, xpos/xquat still hold the kinematics computed at the start of the
last substep (2 ms behind qpos at 5 substeps per tick); mj_kinematics brings them to qpos, so the poses match
sim_time exactly. It is safe for the simulation: the next mj_step recomputes every derived position quantity
from qpos before using it, and the recorder stores qpos, not xpos (a test checks that a session rendered every
tick stays bitwise identical to one never rendered). It costs about 1 us for the Panda scenes.

Poses are float32 (3 * nbody positions, 4 * nbody quaternions w, x, y, z, world frame, body 0 is the world),
about 0.1 um resolution at the scale of a table: enough to draw, a third of the bytes of doubles.
"""

from __future__ import annotations

import time

import mujoco
import numpy as np

from vrx.v1 import state_pb2
from vrx_sim.session import SimSession, TickResult


def session_state(
    sim: SimSession,
    result: TickResult | None = None,
    stamp_ns: int | None = None,
) -> state_pb2.SessionState:
    """The rendering state of the session's current tick. result: the tick's outcome (None: the initial state,
    before any tick). stamp_ns: the worker clock at publication (default time.time_ns())."""
    model, data = sim.model, sim.data
    mujoco.mj_kinematics(model, data)
    phase = result.phase if result is not None else 0
    inp = sim.gate.latest  # the input the last tick applied (None: none yet this episode)
    state = state_pb2.SessionState(
        tick=sim.tick_count,
        sim_time=float(data.time),
        phase=phase,
        phase_name=sim.task.phases[phase],
        episode_time=sim.episode_time,
        success=bool(result.success) if result is not None else False,
        grasped=bool(result.grasped) if result is not None else False,
        input_seq=inp.seq if inp is not None else 0,
        input_stamp_ns=inp.stamp_ns if inp is not None else 0,
        state_stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns,
    )
    state.body_pos.extend(data.xpos.astype(np.float32).ravel().tolist())
    state.body_quat.extend(data.xquat.astype(np.float32).ravel().tolist())
    return state


def body_poses(state: state_pb2.SessionState, nbody: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(positions (nbody, 3), quaternions (nbody, 4)) as float64 from a SessionState; nbody checks the size."""
    pos = np.asarray(state.body_pos, dtype=np.float64)
    quat = np.asarray(state.body_quat, dtype=np.float64)
    n = pos.size // 3
    if pos.size != 3 * n or quat.size != 4 * n or (nbody is not None and n != nbody):
        expected = f"{nbody} bodies" if nbody is not None else "3 positions and 4 quaternion values per body"
        raise ValueError(
            f"SessionState at tick {state.tick} has {pos.size} position and {quat.size} quaternion values; "
            f"expected {expected}"
        )
    return pos.reshape(n, 3), quat.reshape(n, 4)


def site_position(model: mujoco.MjModel, site: int, pos: np.ndarray, quat: np.ndarray) -> np.ndarray:
    """World position of a site from the pose of its body (site_xpos as MuJoCo computes it)."""
    body = int(model.site_bodyid[site])
    out = np.zeros(3)
    mujoco.mju_rotVecQuat(out, model.site_pos[site], quat[body])
    return out + pos[body]
