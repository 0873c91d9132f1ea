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

import functools
import time

import mujoco
import numpy as np

from vrx.v1 import state_pb2
from vrx_sim.protowire import (
    WIRE_FIXED64,
    WIRE_LEN,
    WIRE_VARINT,
    double_field,
    packed_prefix,
    string_field,
    tag,
    varint_field,
)
from vrx_sim.session import SimSession, TickResult


class SessionStateEncoder:
    """Serialises the SessionState of sessions on one model straight from MjData (`vrx_sim.protowire`): the
    poses are two packed float32 fields, a list of 7 * nbody Python floats apiece when built as a message."""

    def __init__(self, model: mujoco.MjModel) -> None:
        f = state_pb2.SessionState.DESCRIPTOR.fields_by_name

        def t(name: str, wire: int) -> bytes:
            return tag(f[name].number, wire)

        self._tick, self._sim_time = t("tick", WIRE_VARINT), t("sim_time", WIRE_FIXED64)
        self._pos = packed_prefix(f["body_pos"].number, 3 * model.nbody, 4)
        self._quat = packed_prefix(f["body_quat"].number, 4 * model.nbody, 4)
        self._phase, self._phase_name = t("phase", WIRE_VARINT), t("phase_name", WIRE_LEN)
        self._episode_time, self._success = t("episode_time", WIRE_FIXED64), t("success", WIRE_VARINT)
        self._input_seq, self._input_stamp = t("input_seq", WIRE_VARINT), t("input_stamp_ns", WIRE_VARINT)
        self._state_stamp, self._grasped = t("state_stamp_ns", WIRE_VARINT), t("grasped", WIRE_VARINT)
        numbers = [f[n].number for n in state_pb2.SessionState.DESCRIPTOR.fields_by_name]
        if numbers != list(range(1, 13)):  # encode() writes the fields in this order
            raise RuntimeError("SessionState's fields changed: update SessionStateEncoder.encode")

    def encode(self, sim: SimSession, result: TickResult | None, stamp_ns: int) -> bytes:
        model, data = sim.model, sim.data
        mujoco.mj_kinematics(model, data)
        phase = result.phase if result is not None else 0
        inp = sim.gate.latest  # the input the last tick applied (None: none yet this episode)
        return b"".join(
            (
                varint_field(self._tick, sim.tick_count),
                double_field(self._sim_time, data.time),
                self._pos,
                data.xpos.astype(np.float32).tobytes(),
                self._quat,
                data.xquat.astype(np.float32).tobytes(),
                varint_field(self._phase, phase),
                string_field(self._phase_name, sim.task.phases[phase]),
                double_field(self._episode_time, sim.episode_time),
                varint_field(self._success, result is not None and result.success),
                varint_field(self._input_seq, inp.seq if inp is not None else 0),
                varint_field(self._input_stamp, inp.stamp_ns if inp is not None else 0),
                varint_field(self._state_stamp, stamp_ns),
                varint_field(self._grasped, result is not None and result.grasped),
            )
        )


_encoder = functools.lru_cache(maxsize=16)(SessionStateEncoder)  # one per model (MjModel hashes by identity)


def session_state_bytes(sim: SimSession, result: TickResult | None = None, stamp_ns: int | None = None) -> bytes:
    """The rendering state of the session's current tick, serialised. result: the tick's outcome (None: the
    initial state, before any tick). stamp_ns: the worker clock at publication (default time.time_ns())."""
    return _encoder(sim.model).encode(sim, result, time.time_ns() if stamp_ns is None else stamp_ns)


def session_state(
    sim: SimSession,
    result: TickResult | None = None,
    stamp_ns: int | None = None,
) -> state_pb2.SessionState:
    """session_state_bytes as a message."""
    return state_pb2.SessionState.FromString(session_state_bytes(sim, result, stamp_ns))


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
